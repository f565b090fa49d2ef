"""Merge what bench/production_gpu.sh brought back (production-json.tgz: every JSON an
`avatarbake build` of examples/production wrote) into one result file under bench/results/.

  python3 bench/production_results.py DIR/production-json.tgz [more.tgz ...] --card "NVIDIA H200" --rev REV

Later archives of the same build (a build carried on in a second call) win where both hold a
stage. The file keeps each stage's JSON outputs and its provenance (wall time, device, info),
and lists the stages that had not finished.
"""
from __future__ import annotations

import argparse
import json
import sys
import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("ingest", "rig", "garment", "fit_physics", "fit_appearance", "asset", "simulate/test", "bake/test",
          "eval_physics", "render/test", "eval_appearance", "stress", "speed_error", "peer", "report")
# bulky per-iteration or per-frame lists that the summary does not need
DROP = {"history", "loss", "psnr", "gaussians_curve", "frame_s", "frame_cpu_s", "host_s", "substep_loop_s",
        "substep_loop_cpu_s", "host_parts_s"}


def _trim(value):
    if isinstance(value, dict):
        return {k: _trim(v) for k, v in value.items() if not (k in DROP and isinstance(v, (list, dict)))}
    if isinstance(value, list):
        return [_trim(v) for v in value]
    return value


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("archives", nargs="+")
    ap.add_argument("--card", required=True)
    ap.add_argument("--rev", required=True)
    ap.add_argument("--note", default="")
    args = ap.parse_args()
    files: dict[str, dict] = {}
    for archive in args.archives:
        with tarfile.open(archive) as tar:
            for member in tar.getmembers():
                if member.isfile() and member.name.endswith(".json"):
                    files[member.name.removeprefix("./")] = json.load(tar.extractfile(member))
    stages = {}
    for stage in STAGES:
        prov = files.get(f"{stage}/avatarbake.provenance.json")
        if prov is None:
            continue
        outputs = {name.split("/")[-1]: _trim(value) for name, value in files.items()
                   if name.startswith(stage + "/") and not name.endswith("avatarbake.provenance.json")}
        stages[stage] = {"wall_s": prov.get("wall_s"), "info": _trim(prov.get("info", {})),
                         "params": prov.get("params"), "outputs": outputs}
    record = {"benchmark": "production build", "project": "examples/production", "card": args.card,
              "git_rev": args.rev, "note": args.note, "stages": stages,
              "not_finished": [s for s in STAGES if s not in stages]}
    slug = args.card.lower().replace(" ", "-")
    path = ROOT / "bench" / "results" / f"production-{slug}-{args.rev}.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"{path}: {len(stages)} stages, not finished: {', '.join(record['not_finished']) or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
