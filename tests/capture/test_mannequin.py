"""The procedural body: closed, humanoid skeleton, sane skin weights, deterministic, and a
variant that really interpenetrates."""
from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from stages.capture import make_mannequin, pose_vertices
from stages.capture.mannequin import JOINT, JOINT_NAMES, PARENTS, _make_mannequin_cached, bind_pose_local_transforms
from stages.capture.skinning import compose, rotation_y


@pytest.fixture(scope="module", params=["default", "interpenetrating"])
def body(request):
    return make_mannequin(request.param)


def test_watertight_and_sized(body):
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.euler_number == 2  # one closed genus-0 surface
    assert mesh.volume > 0  # outward-facing triangles
    assert 5_000 <= len(body.faces) <= 20_000
    assert 1.7 < body.vertices[:, 1].max() - body.vertices[:, 1].min() < 1.85
    assert mesh.area_faces.min() > 1e-7


def test_skeleton(body):
    assert len(JOINT_NAMES) >= 20
    for name in ["pelvis", "spine_01", "spine_02", "spine_03", "neck", "head", "clavicle_l", "upperarm_l",
                 "lowerarm_l", "hand_r", "thigh_l", "calf_r", "foot_l", "ball_r"]:
        assert name in JOINT
    assert PARENTS[0] == -1 and all(0 <= p < j for j, p in enumerate(PARENTS) if j)
    rest = body.rest_transforms
    np.testing.assert_allclose(np.linalg.det(rest[:, :3, :3]), 1.0, atol=1e-9)


def test_skin_weights(body):
    weights = body.skin_weights
    assert weights.shape[1] <= 4 and body.skin_indices.shape == weights.shape
    assert np.all(weights >= 0)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-9)
    # Smooth: across any edge the weight a joint gives changes by well under 1 (no seams
    # where a vertex jumps from one bone to another).
    dense = np.zeros((len(weights), len(JOINT_NAMES)))
    np.put_along_axis(dense, body.skin_indices.astype(int), weights, axis=1)
    edges = np.concatenate([body.faces[:, [0, 1]], body.faces[:, [1, 2]]])
    jump = np.abs(dense[edges[:, 0]] - dense[edges[:, 1]]).max(axis=1)
    assert np.percentile(jump, 99) < 0.3 and jump.max() < 0.75
    # The fingertips (default A-pose: the vertex furthest left) follow the hand, the toes the ball.
    if body.variant == "default":
        assert body.skin_indices[body.vertices[:, 0].argmax(), 0] == JOINT["hand_l"]
        assert body.skin_indices[body.vertices[:, 2].argmax(), 0] in (JOINT["ball_l"], JOINT["ball_r"])


def test_uvs(body):
    assert body.uv.shape == (len(body.vertices), 2)
    assert body.uv.min() >= 0 and body.uv.max() <= 1


def test_lbs_identity_and_rigid_motion(body):
    local = np.repeat(body.rest_transforms[None], 2, axis=0)
    turn = rotation_y(0.7)
    local[1, 0] = compose(turn, np.array([0.1, 0.0, 0.2])) @ local[1, 0]
    posed = pose_vertices(body.vertices, body.skin_indices, body.skin_weights, body.bind_transforms, PARENTS, local)
    np.testing.assert_allclose(posed[0], body.vertices, atol=1e-9)
    np.testing.assert_allclose(posed[1], body.vertices @ turn.T + [0.1, 0.0, 0.2], atol=1e-9)


def test_default_bind_pose_is_the_identity_rotation_skeleton():
    body = make_mannequin()
    np.testing.assert_allclose(body.rest_transforms, bind_pose_local_transforms(), atol=1e-12)


def test_deterministic_and_fast():
    start = time.perf_counter()
    fresh = _make_mannequin_cached.__wrapped__("default", 0.0185)
    elapsed = time.perf_counter() - start
    cached = make_mannequin()
    np.testing.assert_array_equal(fresh.vertices, cached.vertices)
    np.testing.assert_array_equal(fresh.faces, cached.faces)
    # Budget 5 s on a quiet core; the CI/dev machine is shared, so allow slack.
    assert elapsed < 10.0, elapsed


def winding_numbers(points, vertices, faces):
    """Generalised winding number of a closed mesh at points (1 inside, 2 in an overlap)."""
    total = np.zeros(len(points))
    for start in range(0, len(faces), 4000):
        tri = vertices[faces[start:start + 4000]]
        a, b, c = (tri[None, :, k] - points[:, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
        numerator = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        denominator = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
        total += 2 * np.arctan2(numerator, denominator).sum(axis=1)
    return total / (4 * np.pi)


def _points_just_inside(body, joint, count=300):
    mesh = trimesh.Trimesh(body.vertices, body.faces, process=False)
    dominant = np.flatnonzero((body.skin_indices[:, 0] == JOINT[joint]) & (body.skin_weights[:, 0] > 0.6))
    pick = dominant[np.linspace(0, len(dominant) - 1, count).astype(int)]
    return body.vertices[pick] - 0.004 * mesh.vertex_normals[pick]


@pytest.mark.parametrize("joint", ["thigh_l", "upperarm_r"])
def test_interpenetrating_variant_overlaps_and_default_does_not(joint):
    default, variant = make_mannequin(), make_mannequin("interpenetrating")
    w_default = winding_numbers(_points_just_inside(default, joint), default.vertices, default.faces)
    w_variant = winding_numbers(_points_just_inside(variant, joint), variant.vertices, variant.faces)
    assert np.all(np.abs(w_default - 1) < 0.1)  # every sample inside exactly once
    assert np.sum(w_variant > 1.5) >= 5  # some samples inside the other thigh / the chest too
    assert trimesh.Trimesh(variant.vertices, variant.faces, process=False).is_watertight
