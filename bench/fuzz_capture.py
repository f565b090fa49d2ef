"""The capture fuzz of tests/capture/test_fuzz.py, with its counts written to bench/results/fuzz.json.

  python3 bench/fuzz_capture.py [--damages 200] [--seed 0]

Same damages as the test for the same seed (tests/capture/capture_fuzz.py): each a seeded byte
flip, truncation, deletion, removed / mistyped / huge / swapped JSON field or a path pointing
out of the capture, on a copy of the tests' tiny capture, ingested by the ingest stage's code.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "capture")]

from bench.benchmeta import git_rev, machine  # noqa: E402


def main() -> int:
    import capture_fuzz
    from conftest import tiny_capture_arrays

    from stages.capture import write_capture

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--damages", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        pristine = write_capture(Path(tmp) / "pristine" / "capture", **tiny_capture_arrays())
        scratch = Path(tmp) / "scratch"
        scratch.mkdir()
        t = time.perf_counter()
        result = capture_fuzz.fuzz(pristine, scratch, args.damages, args.seed)
        wall = time.perf_counter() - t
    record = {"benchmark": "capture fuzz", "git_rev": git_rev(), "machine": machine("cpu"), "wall_s": round(wall, 1),
              "outcomes": {"refused": "exit 2 with a message naming a file of the capture",
                           "accepted": "the damaged capture is one the format allows",
                           "crash": "any other error, or a refusal naming no file"},
              **{k: v for k, v in result.items() if k != "cases"},
              "accepted_cases": [c for c in result["cases"] if c["outcome"] == "accepted"],
              "crash_cases": [c for c in result["cases"] if c["outcome"] == "crash"]}
    path = ROOT / "bench" / "results" / "fuzz.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"{path}: {result['counts']} in {wall:.1f} s")
    return 1 if result["counts"]["crash"] or result["counts"]["read_outside"] else 0


if __name__ == "__main__":
    sys.exit(main())
