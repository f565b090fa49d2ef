"""What a capture's Cycles renders cost on this machine: seconds an image at the demo's and the
production capture's sizes and samples, and the whole capture's render time extrapolated.

  python3 bench/render_timing.py [--frames 1] [--configs 128x16 512x64]

Renders the generator's scene (the demo capture's garment and motions, garment frames posed
kinematically: the render cost does not depend on the cloth's dynamics) from 8 cameras, for the
first --frames frames, with the same call the synth stage makes. Writes
bench/results/render-timing-cpu.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.benchmeta import git_rev, machine  # noqa: E402

CAPTURE_FRAMES, CAMERAS = 80, 8   # the demo and production captures: 2 clips of 40 frames, 8 cameras


def main() -> int:
    from stages.capture import make_cameras, make_scene
    from stages.capture.blender_render import render_with_blender

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1)
    ap.add_argument("--configs", nargs="+", default=["128x16", "512x64"], help="SIZExSAMPLES")
    args = ap.parse_args()
    scene = make_scene(garment="skirt", clips=(("train", "walk"), ("test", "spin")), frames_per_clip=40,
                       garment_resolution=0.72)
    n = args.frames
    arrays = {"body_verts": scene.body_frames[:n].astype(np.float32), "body_faces": scene.body.faces,
              "body_uv": scene.body.uv, "garment_verts": scene.kinematic_garment_frames()[:n].astype(np.float32),
              "garment_faces": scene.garment.faces, "garment_uv": scene.garment.uv}
    record = {"benchmark": "render timing", "git_rev": git_rev(), "machine": machine("cpu"), "frames": n,
              "cameras": CAMERAS, "renderer": "Blender Cycles, CPU path tracing, denoise off (as the synth stage)",
              "configs": []}
    for config in args.configs:
        size, samples = (int(v) for v in config.split("x"))
        cameras = make_cameras(n=CAMERAS, width=size, height=size)
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            log = render_with_blender(arrays, [c.to_json() for c in cameras], tmp, samples=samples, seed=0, denoise="off")
            wall = time.perf_counter() - t
        per_image = wall / (n * CAMERAS)
        row = {"size": size, "samples": samples, "images": n * CAMERAS, "wall_s": round(wall, 1),
               "s_per_image": round(per_image, 2), "blender": log.get("blender") if isinstance(log, dict) else None,
               "capture_images": CAPTURE_FRAMES * CAMERAS,
               "capture_render_estimate_h": round(per_image * CAPTURE_FRAMES * CAMERAS / 3600, 2)}
        record["configs"].append(row)
        print(json.dumps(row), flush=True)
    path = ROOT / "bench" / "results" / "render-timing-cpu.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
