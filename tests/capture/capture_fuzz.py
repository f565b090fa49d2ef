"""Seeded random damage of a capture folder, run through the ingest stage's own code.

Used by tests/capture/test_fuzz.py and bench/fuzz_capture.py (which writes the counts to
bench/results/fuzz.json). A damage is one of DAMAGES applied to one file of a copy of the
capture. Each damaged copy is ingested in this process; the outcome is

  refused   an InputError whose message names a file of the capture,
  accepted  no error: the damage left a capture the format allows (a flipped pixel bit, a
            swapped pair of equal-typed values),
  crash     anything else (a traceback a user would see), or a refusal naming no file.

Every file the ingest opens is recorded (an audit hook); a read of the sentinel file that
path-escape damages point at counts as `read_outside`.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np

DAMAGES = ("flip", "truncate", "delete_file", "remove_field", "wrong_type", "huge_number", "swap_fields",
           "path_escape")
JSON_DAMAGES = {"remove_field", "wrong_type", "huge_number", "swap_fields", "path_escape"}
SENTINEL = "outside-the-capture.txt"

_opened: list[str] | None = None


def _audit(event, args):
    if _opened is not None and event == "open" and args and isinstance(args[0], (str, bytes)):
        _opened.append(args[0] if isinstance(args[0], str) else args[0].decode(errors="replace"))


sys.addaudithook(_audit)   # audit hooks cannot be removed; it records only while _opened is a list


def _json_paths(value, prefix=()):
    """Every (path, value) under a JSON value, containers included (not the root)."""
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield prefix + (key,), child
        yield from _json_paths(child, prefix + (key,))


def _get(doc, path):
    for key in path:
        doc = doc[key]
    return doc


def _damage_json(doc, kind: str, rng, sentinel: Path) -> str:
    paths = list(_json_paths(doc))
    if kind == "remove_field":
        entries = [p for p, _ in paths if isinstance(_get(doc, p[:-1]), dict)] or [p for p, _ in paths]
        path = entries[rng.integers(len(entries))]
        del _get(doc, path[:-1])[path[-1]]
        return f"removed {'/'.join(map(str, path))}"
    if kind == "wrong_type":
        path, value = paths[rng.integers(len(paths))]
        options = [v for v in ("text", [], {}, None, True, -1, 0.5) if type(v) is not type(value)]
        _get(doc, path[:-1])[path[-1]] = options[rng.integers(len(options))]
        return f"{'/'.join(map(str, path))} of the wrong type"
    if kind == "huge_number":
        numbers = [p for p, v in paths if isinstance(v, (int, float)) and not isinstance(v, bool)] or [p for p, _ in paths]
        path = numbers[rng.integers(len(numbers))]
        _get(doc, path[:-1])[path[-1]] = [1e308, -1e308, 10 ** 30, -(10 ** 30), 5e-324][rng.integers(5)]
        return f"{'/'.join(map(str, path))} huge"
    if kind == "swap_fields":
        dicts = [p for p, v in paths if isinstance(v, dict) and len(v) >= 2] + ([()] if len(doc) >= 2 else [])
        path = dicts[rng.integers(len(dicts))]
        parent = _get(doc, path)
        a, b = rng.choice(list(parent), 2, replace=False)
        parent[a], parent[b] = parent[b], parent[a]
        return f"swapped {a} and {b} in {'/'.join(map(str, path)) or 'the root'}"
    strings = [p for p, v in paths if isinstance(v, str)] or [p for p, _ in paths]
    path = strings[rng.integers(len(strings))]
    _get(doc, path[:-1])[path[-1]] = str(sentinel) if rng.random() < 0.5 else f"../{sentinel.name}"
    return f"{'/'.join(map(str, path))} points outside the capture"


def damage(capture: Path, rng, sentinel: Path) -> dict:
    """Apply one seeded damage to one file of ``capture`` (a copy). Returns what was done."""
    files = sorted(p for p in capture.rglob("*") if p.is_file())
    kind = DAMAGES[rng.integers(len(DAMAGES))]
    if kind in JSON_DAMAGES:
        files = [p for p in files if p.suffix == ".json"]
    target = files[rng.integers(len(files))]
    rel = target.relative_to(capture).as_posix()
    if kind == "delete_file":
        target.unlink()
        return {"kind": kind, "file": rel, "what": "deleted"}
    if kind in JSON_DAMAGES:
        doc = json.loads(target.read_text())
        what = _damage_json(doc, kind, rng, sentinel)
        target.write_text(json.dumps(doc))
        return {"kind": kind, "file": rel, "what": what}
    data = bytearray(target.read_bytes())
    if kind == "truncate":
        size = int(rng.integers(len(data))) if data else 0
        target.write_bytes(bytes(data[:size]))
        return {"kind": kind, "file": rel, "what": f"truncated to {size} of {len(data)} bytes"}
    count = int(rng.integers(1, 9))
    for pos in rng.integers(0, len(data), count):
        data[pos] ^= 1 << int(rng.integers(8))
    target.write_bytes(bytes(data))
    return {"kind": kind, "file": rel, "what": f"{count} bit(s) flipped"}


def ingest(capture: Path, out: Path):
    """Run the ingest stage's code on ``capture`` into ``out``, as a build's worker would."""
    from pipeline.stage import Context
    from stages.ingest import Ingest, IngestParams

    ctx = Context(task="ingest", stage="ingest", motion=None, params=IngestParams(), inputs={"capture": capture},
                  out=out, publish_dir=out, project_dir=capture.parent, provenance={})
    Ingest().run(ctx)


def names_a_file(message: str, capture: Path) -> bool:
    names = {p.relative_to(capture).as_posix() for p in capture.rglob("*")} | {"capture.json", "cameras.json"}
    return any(name in message for name in names) or str(capture) in message


def fuzz(pristine: Path, scratch: Path, count: int, seed: int = 0) -> dict:
    """``count`` damages of copies of ``pristine``, each ingested. Returns counts and cases."""
    from pipeline.stage import InputError

    global _opened
    sentinel = scratch / SENTINEL
    sentinel.write_text("not part of any capture\n")
    counts = {"refused": 0, "accepted": 0, "crash": 0, "read_outside": 0}
    by_kind: dict[str, dict[str, int]] = {k: {"refused": 0, "accepted": 0, "crash": 0} for k in DAMAGES}
    cases = []
    for i in range(count):
        rng = np.random.default_rng((seed, i))
        capture, out = scratch / f"capture-{i}", scratch / f"out-{i}"
        shutil.copytree(pristine, capture)
        out.mkdir()
        case = {"index": i, **damage(capture, rng, sentinel)}
        _opened = []
        try:
            ingest(capture, out)
            case["outcome"] = "accepted"
        except InputError as exc:
            case["outcome"] = "refused" if names_a_file(str(exc), capture) else "crash"
            case["message"] = str(exc)[:300]
        except Exception as exc:  # noqa: BLE001 - a crash is what this looks for
            case["outcome"], case["message"] = "crash", f"{type(exc).__name__}: {exc}"[:300]
        finally:
            opened, _opened = _opened, None
        if any(Path(p).name == SENTINEL for p in opened):
            counts["read_outside"] += 1
            case["read_outside"] = True
        counts[case["outcome"]] += 1
        by_kind[case["kind"]][case["outcome"]] += 1
        cases.append(case)
        shutil.rmtree(capture)
        shutil.rmtree(out)
    return {"damages": count, "seed": seed, "counts": counts, "by_kind": by_kind, "cases": cases}
