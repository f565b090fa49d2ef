"""Same inputs, same bytes: two clean builds of the tiny project write identical outputs, and a
forced rerun that rewrites the same bytes rebuilds nothing downstream.

Clock readings live in each stage's avatarbake.provenance.json (not an output: its digest is
not part of what downstream keys see). The measurement stages (stress, speed_error, peer) and
the report exist to show times, so they are not built here.
"""
import json
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from test_physics_chain import PROJECT  # noqa: E402
from tiny_capture import cli, write_tiny_capture  # noqa: E402

TARGETS = ("bake", "render", "eval_physics", "eval_appearance")


def _outputs(out: Path) -> dict:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and ".avatarbake" not in p.parts and p.name != "avatarbake.provenance.json"}


@pytest.mark.slow
def test_two_clean_builds_are_byte_identical_and_a_same_bytes_rerun_stops_there(tmp_path):
    builds = []
    for name in ("a", "b"):
        root = tmp_path / name
        write_tiny_capture(root / "capture")
        (root / "avatarbake.toml").write_text(PROJECT.format(dx=0.05))
        cli(root, "build", "-j", "2", *TARGETS)
        builds.append(_outputs(root / "out"))
    a, b = builds
    assert set(a) == set(b)
    assert {rel.split("/")[0] for rel in a} >= {"ingest", "fit_physics", "fit_appearance", "asset", "simulate",
                                                 "bake", "render", "eval_physics", "eval_appearance"}
    differ = sorted(rel for rel in a if a[rel] != b[rel])
    assert not differ, differ
    root = tmp_path / "a"
    cli(root, "build", "--force", "fit_physics", *TARGETS)
    last = json.loads((root / "out/.avatarbake/logs/last-build.json").read_text())
    assert {n for n, t in last["tasks"].items() if t["action"] == "run"} == {"fit_physics"}
