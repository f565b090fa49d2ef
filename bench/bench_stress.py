"""The hard-case stability suite at full scale (issue 5 item 3) on one device, as a result file.

    python bench/bench_stress.py --device cuda:0 [--scale full] [--out DIR]

Same suite and success definition as `avatarbake stress` (stages/stress.py), without the
pipeline's CLI, so it runs where only Warp, numpy and scipy are installed (the GPU machine).
Writes stress-<scale>-<card>.json: {"cases": [...], "success_rate": ..., machine, git revision}.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import benchmeta  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0")
    ap.add_argument("--scale", default="full", choices=("ci", "full"))
    ap.add_argument("--cases", default="", help="comma list (default: all)")
    ap.add_argument("--long-run-frames", type=int, default=None, help="override the scale's long-run length (e.g. 1000 at ci scale on a CPU)")
    ap.add_argument("--out", default=str(HERE / "results"))
    args = ap.parse_args()

    import warp as wp

    from stages.stress import run_stress_suite

    wp.config.quiet = True
    wp.init()
    t0 = time.perf_counter()
    cases = [c for c in args.cases.split(",") if c] or None
    last = [0.0]

    def progress(done, total, label):
        if time.perf_counter() - last[0] > 10:
            last[0] = time.perf_counter()
            print(f"{done}/{total} {label}", flush=True)

    machine = benchmeta.machine(args.device)
    card = re.sub(r"[^A-Za-z0-9]+", "-", str(machine.get("card") or machine.get("cpu") or "unknown")).strip("-").lower()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    long = f"-long{args.long_run_frames}" if args.long_run_frames else ""
    path = out / f"stress-{args.scale}{long}-{card}.json"

    def write(report, complete):
        # rewritten after every case, so a run stopped by a time limit keeps the cases it finished
        rec = dict(machine, benchmark="stress", scale=args.scale, complete=complete,
                   bench_wall_s=round(time.perf_counter() - t0, 1), **report)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(rec, indent=2, sort_keys=True, default=str) + "\n")
        tmp.replace(path)

    result = run_stress_suite(cases, device=args.device, scale=args.scale, progress=progress,
                              long_run_frames=args.long_run_frames, on_case=lambda rep: write(rep, False))
    write(result, True)
    for c in result["cases"]:
        print(f"{c['name']:28s} {'ok' if c['ok'] else 'FAIL'} frames {c.get('frames')} {c.get('reason') or ''}")
    print("success_rate", result["success_rate"], "->", path)
    return 0 if result["success_rate"] == 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
