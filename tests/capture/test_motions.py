"""Motions: valid transforms, start from the bind pose, and do what their names say."""
from __future__ import annotations

import numpy as np
import pytest

from stages.capture import MOTIONS, make_mannequin, make_motion, yaw_turns_per_second
from stages.capture.mannequin import JOINT, PARENTS, bind_pose_local_transforms
from stages.capture.skinning import world_transforms

FPS = 25.0


@pytest.mark.parametrize("name", MOTIONS)
def test_motion_transforms_are_rigid_and_start_at_bind_pose(name):
    motion = make_motion(name, 60, FPS)
    local = motion.local_transforms
    assert local.shape == (60, len(PARENTS), 4, 4) and np.isfinite(local).all()
    rotation = local[..., :3, :3]
    np.testing.assert_allclose(np.einsum("...ji,...jk->...ik", rotation, rotation), np.broadcast_to(np.eye(3), rotation.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0, atol=1e-9)
    np.testing.assert_allclose(local[..., 3, :], np.broadcast_to([0, 0, 0, 1], local[..., 3, :].shape))
    np.testing.assert_allclose(local[0], bind_pose_local_transforms(), atol=1e-9)
    # No joint moves faster than 10 m/s (a spinning hand at 0.7 m, 1.25 turns/s: 5.5 m/s).
    world = world_transforms(local, PARENTS)[..., :3, 3]
    assert np.linalg.norm(np.diff(world, axis=0), axis=-1).max() * FPS < 10.0


@pytest.mark.parametrize("name, at_least", [("spin", 1.0), ("fast_spin", 2.0)])
def test_spin_rate_measured_from_transforms(name, at_least):
    motion = make_motion(name, 50, FPS)
    rate = yaw_turns_per_second(motion.world_transforms(), FPS)
    steady = rate[int(0.4 * FPS):]  # after the 0.3 s spin-up
    assert steady.min() >= at_least * (1 - 1e-9)
    np.testing.assert_allclose(steady, motion.params["turns_per_second"], rtol=1e-6)
    assert rate[0] < 0.1 * at_least  # it starts from rest


def test_jump_leaves_the_ground_and_lands():
    motion = make_motion("jump", 50, FPS, height=0.22)
    pelvis = motion.world_transforms()[:, JOINT["pelvis"], 1, 3]
    rest = pelvis[0]
    assert pelvis.max() - rest == pytest.approx(0.22, abs=0.02)
    assert pelvis.min() < rest - 0.1  # crouches
    assert abs(pelvis[-1] - rest) < 0.01  # back up standing


def test_sit_lowers_hips_to_the_seat_with_feet_in_place():
    motion = make_motion("sit", 50, FPS)
    world = motion.world_transforms()
    assert world[-1, JOINT["thigh_l"], 1, 3] == pytest.approx(0.49, abs=0.02)  # hip at knee height
    feet = world[:, JOINT["foot_l"], :3, 3]
    assert np.abs(feet - feet[0]).max() < 0.005
    thigh_axis = world[-1, JOINT["calf_l"], :3, 3] - world[-1, JOINT["thigh_l"], :3, 3]
    assert abs(thigh_axis[1]) < 0.02  # thighs horizontal


def test_walk_moves_forward_and_alternates_legs():
    motion = make_motion("walk", 75, FPS, speed=0.6)
    world = motion.world_transforms()
    travelled = world[-1, 0, 2, 3] - world[0, 0, 2, 3]
    assert travelled == pytest.approx(0.6 * (74 / FPS - 0.15), abs=0.05)
    left, right = world[:, JOINT["foot_l"], 2, 3], world[:, JOINT["foot_r"], 2, 3]
    lead = np.sign(left - right)[10:]
    assert (lead > 0).any() and (lead < 0).any()


def test_arm_raise_lifts_hands_above_the_head():
    world = make_motion("arm_raise", 50, FPS).world_transforms()
    hands = world[-1, [JOINT["hand_l"], JOINT["hand_r"]], 1, 3]
    assert np.all(hands > world[-1, JOINT["head"], 1, 3])


def test_posing_keeps_the_variant_closed():
    """Motions compose on the rig's own bind rotations: frame 0 of the variant is its bind pose."""
    variant = make_mannequin("interpenetrating")
    motion = make_motion("walk", 5, FPS, rest_local=variant.rest_transforms)
    np.testing.assert_allclose(variant.pose(motion.local_transforms[0]), variant.vertices, atol=1e-9)
