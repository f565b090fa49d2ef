"""The numpy <-> Vt helpers and geometry helpers the writers rely on for speed."""
from __future__ import annotations

import numpy as np
from pxr import Gf

from usd_io import _vt
from usd_io._common import extents_per_frame, vertex_normals


def test_fast_vt_fill_is_active_and_exact():
    assert _vt._FAST_PATH_OK
    values = np.random.default_rng(0).normal(size=(1001, 3)).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(_vt.vec3f_array(values)), values)
    assert len(_vt.vec3f_array(np.zeros((0, 3)))) == 0
    np.testing.assert_array_equal(np.asarray(_vt.int_array([3, -1, 7])), [3, -1, 7])


def test_quaternions_are_wxyz_on_the_numpy_side():
    wxyz = np.array([[0.5, 0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0]], np.float32)
    quats = _vt.quatf_array(wxyz)
    assert quats[0] == Gf.Quatf(0.5, 0.1, 0.2, 0.3)
    np.testing.assert_array_equal(_vt.quatf_to_numpy(quats), wxyz)


def test_matrices_are_column_vector_on_the_numpy_side():
    m = np.eye(4)
    m[:3, 3] = [1, 2, 3]
    usd = _vt.matrix4d(m)
    assert usd.ExtractTranslation() == Gf.Vec3d(1, 2, 3)
    np.testing.assert_array_equal(_vt.matrices_to_numpy(_vt.matrix4d_array(m[None])), m[None])


def reference_normals(points, faces):
    corners = points[faces]
    face_normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    accumulated = np.zeros_like(points, dtype=np.float64)
    for corner in range(3):
        np.add.at(accumulated, faces[:, corner], face_normals)
    length = np.linalg.norm(accumulated, axis=1, keepdims=True)
    return np.divide(accumulated, length, out=np.zeros_like(accumulated), where=length > 0)


def test_vertex_normals_match_a_scatter_add_reference():
    rng = np.random.default_rng(5)
    # A fan (one vertex of valence 12) plus an unused vertex: irregular valence, zero normal.
    ring = np.stack([np.cos(np.linspace(0, 2 * np.pi, 12, endpoint=False)), np.sin(np.linspace(0, 2 * np.pi, 12, endpoint=False)), rng.normal(0, 0.1, 12)], 1)
    points = np.concatenate([[[0, 0, 0.3]], ring, [[5, 5, 5]]]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 12] for i in range(12)])
    frames = np.stack([points + rng.normal(0, 0.02, points.shape).astype(np.float32) for _ in range(37)])
    computed = vertex_normals(frames, faces, frames_per_block=8)
    for frame in (0, 17, 36):
        np.testing.assert_allclose(computed[frame], reference_normals(frames[frame], faces), atol=1e-6)
    np.testing.assert_array_equal(computed[:, -1], 0.0)
    np.testing.assert_allclose(vertex_normals(points, faces), reference_normals(points, faces), atol=1e-6)


def test_extents_per_frame_match_numpy_min_max():
    frames = np.random.default_rng(2).normal(size=(7, 1001, 3)).astype(np.float32)
    boxes = extents_per_frame(frames)
    np.testing.assert_array_equal(boxes[:, 0], frames.min(axis=1))
    np.testing.assert_array_equal(boxes[:, 1], frames.max(axis=1))
