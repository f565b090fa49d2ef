"""Tiny known-answer appearance scenes: a low-resolution skirt scene, 2 cameras at 48x64,
target images rendered from known Gaussians (solver/gaussians/synthetic.py)."""
import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
sys.path.insert(0, str(Path(__file__).resolve().parent))

BODY_SUBSET = 500


@pytest.fixture(scope="session")
def tiny_scene():
    from stages.capture import make_cameras, make_scene

    scene = make_scene("skirt", clips=(("train", "walk"), ("test", "spin")), frames_per_clip=2,
                       garment_resolution=0.25)
    cameras = make_cameras(2, width=48, height=64)
    return scene, cameras


@pytest.fixture(scope="session")
def tiny_data(tiny_scene):
    from solver.gaussians.synthetic import ground_truth_images, solver_camera
    from solver.gaussians.train import TrainingData

    scene, cameras = tiny_scene
    from appearance_scenes import combined

    verts, faces = combined(scene, slice(0, 2))
    images, masks = ground_truth_images(verts, faces, cameras, ao_rays=8)
    nb = len(scene.body.faces)
    sub = np.sort(np.random.default_rng(0).choice(nb, BODY_SUBSET, replace=False))
    carry = np.concatenate([sub, np.arange(nb, len(faces))])
    offset = np.concatenate([np.full(len(sub), 0.5 * np.log(nb / len(sub))), np.zeros(len(faces) - nb)])
    return TrainingData([solver_camera(c) for c in cameras], images, masks, verts, faces, carry, offset)
