"""The synthetic scene: clips on one frame axis, each starting from the bind pose."""
from __future__ import annotations

import numpy as np

from stages.capture import make_scene


def test_clips_follow_each_other_and_start_at_bind_pose():
    scene = make_scene("dress", clips=(("train", "jump"), ("test", "fast_spin")), frames_per_clip=10,
                       garment_resolution=0.25)
    assert [(c.name, c.start, c.end, c.motion) for c in scene.clips] == [("train", 0, 9, "jump"), ("test", 10, 19, "fast_spin")]
    assert scene.body_frames.shape == (20, len(scene.body.vertices), 3)
    for clip in scene.clips:
        np.testing.assert_allclose(scene.body_frames[clip.start], scene.body.vertices, atol=1e-9)
    assert scene.motion_params["test"]["turns_per_second"] >= 2.0
    garment = scene.kinematic_garment_frames()
    np.testing.assert_allclose(garment[0], scene.garment.vertices, atol=1e-9)
    assert not np.allclose(garment[-1], garment[0], atol=1e-3)  # it moves with the body
