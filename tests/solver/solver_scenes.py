"""Small test scenes for the cloth MPM (all SI: metres, kg, s)."""

import numpy as np

from solver.mpm import GarmentMaterial


def sheet(nx: int, nz: int, width: float, depth: float, y: float, center=(0.0, 0.0)):
    """Horizontal (XZ) rectangular sheet at height y, regular right-triangle mesh."""
    xs = np.linspace(-width / 2, width / 2, nx) + center[0]
    zs = np.linspace(-depth / 2, depth / 2, nz) + center[1]
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    v = np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], 1)
    return v, grid_faces(nx, nz)


def vertical_strip(nx: int, ny: int, width: float, length: float, top: float):
    """Strip in the XY plane hanging down from y = top; rows ordered top (row 0) to bottom."""
    xs = np.linspace(-width / 2, width / 2, nx)
    ys = top - np.linspace(0.0, length, ny)
    Y, X = np.meshgrid(ys, xs, indexing="ij")  # row-major over rows (y)
    v = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    return v, grid_faces(ny, nx)


def grid_faces(n0: int, n1: int):
    f = []
    for i in range(n0 - 1):
        for j in range(n1 - 1):
            a = i * n1 + j
            b = a + n1
            f += [[a, a + 1, b], [b, a + 1, b + 1]]
    return np.array(f, dtype=np.int32)


def icosphere(subdiv: int, radius: float, center=(0.0, 0.0, 0.0)):
    """Outward-oriented icosphere (vertices, faces) without trimesh in the solver path."""
    t = (1.0 + 5 ** 0.5) / 2.0
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2), (10, 7, 6), (7, 1, 8),
         (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, dtype=np.float64) / np.linalg.norm(p) for p in v]
    faces = list(f)
    for _ in range(subdiv):
        cache = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        nf = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        faces = nf
    return np.array(verts) * radius + np.asarray(center), np.array(faces, dtype=np.int32)


def static_frames(body_vertices, n_frames: int):
    return np.repeat(np.asarray(body_vertices, dtype=np.float64)[None], n_frames, axis=0)


def barycentric(p, a, b, c):
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    return np.array([1 - v - w, v, w])


def pin_to_triangle(vertices, ids, tri_vertices):
    """Attachment of vertices `ids` to body triangle 0 whose corners are tri_vertices (3,3)."""
    a, b, c = tri_vertices
    bary = np.stack([barycentric(vertices[i], a, b, c) for i in ids])
    return np.asarray(ids, np.int32), np.zeros(len(ids), np.int32), bary


def normal_stretch(positions, faces, d3):
    """r33 per element: the advected d3 along the current unit normal (1 = no normal strain)."""
    tri = positions[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return np.einsum("ij,ij->i", n, d3)


CLOTH = GarmentMaterial(youngs_modulus=5.0e4, density=200.0, thickness=1.0e-3)
