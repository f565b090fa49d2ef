"""A tiny capture for stage tests: the procedural mannequin and a coarse skirt, 2 small cameras.

The garment frames are the skirt skinned to the body (a kinematic stand-in): fine for testing
that stages wire up and write valid files, never used as ground truth for physics accuracy.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np


# For project files of tests that check the physics or the bake, not the appearance: training a
# few iterations instead of fit_appearance's defaults (~100 s a build on 2 cores).
QUICK_APPEARANCE = """
[fit_appearance]
iterations = 20
body_faces = 500
ao_rays = 8
"""


def cli(project, *args, timeout=900):
    """Run `avatarbake -p project ARGS` with the built-in stages; fail with its output."""
    env = {k: v for k, v in os.environ.items() if k != "AVATARBAKE_STAGES"}
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(project), *args],
                          capture_output=True, text=True, env=env, timeout=timeout)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


def write_tiny_capture(folder: Path, frames_per_clip: int = 4, size: int = 32, cameras: int = 2) -> Path:
    """cameras=0 writes a physics-only capture (no cameras, images or masks)."""
    from stages.capture import make_cameras, make_scene, write_capture

    scene = make_scene(garment="skirt", frames_per_clip=frames_per_clip, garment_resolution=0.3)
    garment_frames = scene.kinematic_garment_frames()
    n = len(garment_frames)
    cameras = make_cameras(n=cameras, width=size, height=size) if cameras else []
    rng = np.random.default_rng(0)
    images = {c.name: [rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for _ in range(n)] for c in cameras}
    masks = {c.name: [np.ones((size, size), bool) for _ in range(n)] for c in cameras}
    return write_capture(folder, fps=scene.fps, cameras=cameras, clips=scene.clips, garment_frames=garment_frames,
                         garment_faces=scene.garment.faces, garment_uv=scene.garment.uv,
                         attachment=scene.garment.attachment, images=images, masks=masks if cameras else None,
                         body_rig=scene.rig(), faces_in_every_frame=False)
