"""Attached vertices keep their offset along the body triangle's normal as the body moves."""
import numpy as np

from solver.mpm import GarmentMaterial, simulate_garment


def test_attached_vertex_rides_at_its_normal_offset():
    # A body triangle that translates and tilts; a small sheet hangs from it.
    tri = np.array([[0.0, 1.0, 0.0], [0.3, 1.0, 0.0], [0.0, 1.0, 0.3]])
    frames = []
    for i in range(5):
        angle = 0.15 * i
        rot = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
        frames.append((tri - tri[0]) @ rot.T + tri[0] + np.array([0.02 * i, 0.0, 0.0]))
    frames = np.array(frames)
    faces_body = np.array([[0, 2, 1]])          # normal +Y at the start
    bary = np.array([[0.6, 0.2, 0.2], [0.2, 0.6, 0.2]])
    offset = np.array([0.05, 0.03])
    n0 = np.array([0.0, 1.0, 0.0])
    anchor = bary @ tri[faces_body[0]] + offset[:, None] * n0
    rest = np.vstack([anchor, anchor + [0.0, -0.1, 0.0], anchor[:1] + [0.05, -0.1, 0.0]])
    faces = np.array([[0, 2, 1], [1, 2, 3], [0, 4, 2]])
    att = (np.array([0, 1]), np.array([0, 0]), bary, offset)
    r = simulate_garment(rest, faces, att, faces_body, frames, 25.0, [GarmentMaterial()], dx=0.05,
                         substeps=20, check_depth=False)
    assert r.ok.all()
    for n in range(len(frames)):
        a, b, c = frames[n][faces_body[0]]
        normal = np.cross(b - a, c - a)
        normal /= np.linalg.norm(normal)
        expected = bary @ np.array([a, b, c]) + offset[:, None] * normal
        assert np.abs(r.positions[0, n, :2] - expected).max() < 2e-4, n
