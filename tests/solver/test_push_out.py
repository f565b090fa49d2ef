"""Vertices found inside a closed body are moved just outside it; others and kept ones stay."""
import numpy as np

from solver.mpm import push_out_of_body


def cube(half=0.5):
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def test_push_out_moves_inside_points_to_offset_outside():
    v, f = cube()
    pts = np.array([[0.0, 0.45, 0.0], [0.0, 0.8, 0.0], [0.3, 0.0, 0.0], [0.0, -0.4, 0.1]])
    out, moved = push_out_of_body(pts, v, f, offset=0.01, keep_ids=[3])
    assert moved == 2
    assert np.allclose(out[0], [0.0, 0.51, 0.0], atol=1e-5)     # nearest face is +Y
    assert np.allclose(out[1], pts[1]) and np.allclose(out[3], pts[3])  # outside / kept
    assert np.allclose(out[2], [0.51, 0.0, 0.0], atol=1e-5)
