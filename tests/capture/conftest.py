"""A tiny but complete capture, written once per session and copied for each test that
corrupts it (tests must never modify the session copy)."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from stages.capture import make_cameras, make_scene, write_capture

TINY_FRAMES = 6
TINY_FPS = 25.0


def tiny_capture_arrays():
    """Everything write_capture needs, at a size that writes and validates in well under 1 s."""
    scene = make_scene("skirt", clips=(("train", "walk"), ("test", "spin")), frames_per_clip=TINY_FRAMES // 2,
                       fps=TINY_FPS, garment_resolution=0.25)
    cameras = make_cameras(8, width=24, height=32)
    rng = np.random.default_rng(0)
    images = {c.name: [rng.integers(0, 255, (c.height, c.width, 3), dtype=np.uint8) for _ in range(TINY_FRAMES)]
              for c in cameras}
    masks = {c.name: [rng.random((c.height, c.width)) > 0.5 for _ in range(TINY_FRAMES)] for c in cameras}
    return dict(
        fps=TINY_FPS, cameras=cameras, clips=scene.clips,
        garment_frames=scene.kinematic_garment_frames(),  # a stand-in for tracked cloth
        garment_faces=scene.garment.faces, garment_uv=scene.garment.uv, attachment=scene.garment.attachment,
        images=images, masks=masks, body_rig=scene.rig(), body_frames=scene.body_frames,
        generator={"tool": "tests/capture/conftest.py", "seed": 0},
    )


@pytest.fixture(scope="session")
def tiny_arrays():
    return tiny_capture_arrays()


@pytest.fixture(scope="session")
def pristine_capture(tmp_path_factory, tiny_arrays):
    return write_capture(tmp_path_factory.mktemp("pristine") / "capture", **tiny_arrays)


@pytest.fixture
def capture_copy(pristine_capture, tmp_path):
    """A private copy of the tiny capture, free to corrupt."""
    target = tmp_path / "capture"
    shutil.copytree(pristine_capture, target)
    return target
