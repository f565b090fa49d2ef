"""Does Blender 5.x read our per-prim 3DGS .ply natively? Writes bench/results/blender5-ply-import.json.

  python3 bench/blender5_ply.py --bpy5-python /path/to/venv313/bin/python [--gaussians out/demo/fit_appearance/gaussians.usdc]

bpy 5.x needs Python 3.13 (bpy 4.5, in .venv-blender, is 3.11): e.g.
  python3.13 -m venv /tmp/venv-b5 && /tmp/venv-b5/bin/pip install 'bpy>=5.3'
Each splat prim of the Gaussians layer is written as its own .ply (as fit_appearance does), read
by tests/dcc/blender5_ply_read.py under bpy 5, and its attributes compared with ours.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.benchmeta import git_rev  # noqa: E402


def main() -> int:
    import usd_io

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bpy5-python", required=True)
    ap.add_argument("--gaussians", default=str(ROOT / "out" / "demo" / "fit_appearance" / "gaussians.usdc"))
    args = ap.parse_args()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    record = {"benchmark": "blender 5 ply import", "git_rev": git_rev(), "gaussians": args.gaussians, "parts": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for part, splats in usd_io.read_gaussians(args.gaussians).items():
            ply = usd_io.write_gaussians_ply(Path(tmp) / f"gaussians_{part}.ply", splats)
            out = Path(tmp) / part
            proc = subprocess.run([args.bpy5_python, str(ROOT / "tests" / "dcc" / "blender5_ply_read.py"), str(ply), str(out)],
                                  capture_output=True, text=True, timeout=600, env=env)
            if proc.returncode != 0:
                record["parts"][part] = {"error": (proc.stderr or proc.stdout)[-1500:]}
                continue
            report = json.loads((out / "report.json").read_text())
            ours = usd_io.read_gaussians_ply(ply)
            got = {p.stem: np.load(p) for p in out.glob("*.npy")}
            dc = np.asarray(ours.sh_coefficients)[:, 0]
            radiance = got.get("radiance_base")
            record["blender"] = report["blender"]
            record["parts"][part] = {
                "points": report.get("points"), "ours": int(len(ours.positions)), "attributes": report["attributes"],
                "max_abs_position": float(np.abs(got["position"] - ours.positions).max()),
                "max_abs_scale_linear": float(np.abs(got["scale"] - ours.scales).max()),
                "max_quaternion_mismatch": float(np.abs(np.abs((got["rotation"] * ours.orientations).sum(1)) - 1).max()),
                "max_abs_radiance_rgb_vs_sh_dc": float(np.abs(radiance[:, :3] - dc).max()) if radiance is not None else None,
                "max_abs_radiance_alpha_vs_opacity": float(np.abs(radiance[:, 3] - ours.opacities).max()) if radiance is not None else None,
            }
    path = ROOT / "bench" / "results" / "blender5-ply-import.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record, indent=1))
    return 0 if all("error" not in p for p in record["parts"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
