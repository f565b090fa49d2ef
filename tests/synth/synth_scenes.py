"""Tiny procedural scenes for the capture back-end tests (numpy only)."""

from __future__ import annotations

import numpy as np


def uv_sphere(radius=0.15, center=(0.0, 1.0, 0.0), n_lat=12, n_lon=20):
    """Closed UV sphere, outward-facing (CCW seen from outside). Returns verts, faces, uvs."""
    verts = [(0.0, radius, 0.0)]
    uvs = [(0.5, 1.0)]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append((radius * np.sin(th) * np.cos(ph), radius * np.cos(th), radius * np.sin(th) * np.sin(ph)))
            uvs.append((j / n_lon, 1.0 - i / n_lat))
    verts.append((0.0, -radius, 0.0))
    uvs.append((0.5, 0.0))
    verts = np.asarray(verts) + np.asarray(center)
    faces = []
    ring = lambda i, j: 1 + (i - 1) * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        faces.append((0, ring(1, j + 1), ring(1, j)))
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces.append((a, b, d))
            faces.append((a, d, c))
    last = len(verts) - 1
    for j in range(n_lon):
        faces.append((last, ring(n_lat - 1, j), ring(n_lat - 1, j + 1)))
    return verts.astype(np.float64), np.asarray(faces, dtype=np.int64), np.asarray(uvs, dtype=np.float32)


def cone_skirt(top_radius, bottom_radius, top_y, bottom_y, n_rings=8, n_around=24, center_xz=(0.0, 0.0)):
    """Open conical frustum (a skirt) as a triangle mesh with UVs; ring 0 is the waistband."""
    verts, uvs = [], []
    for i in range(n_rings):
        s = i / (n_rings - 1)
        r = (1 - s) * top_radius + s * bottom_radius
        y = (1 - s) * top_y + s * bottom_y
        for j in range(n_around):
            ph = 2 * np.pi * j / n_around
            verts.append((center_xz[0] + r * np.cos(ph), y, center_xz[1] + r * np.sin(ph)))
            uvs.append((j / n_around, 1.0 - s))
    faces = []
    for i in range(n_rings - 1):
        for j in range(n_around):
            a = i * n_around + j
            b = i * n_around + (j + 1) % n_around
            c = a + n_around
            d = b + n_around
            # outward normals
            faces.append((a, c, b))
            faces.append((b, c, d))
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64), np.asarray(uvs, dtype=np.float32)


def closest_triangle_bary(points, verts, faces):
    """Brute-force closest body triangle and barycentric coordinates of each point's projection
    onto the triangle's plane, clamped into the triangle (tiny meshes only)."""
    tri_ids, barys = [], []
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    for p in points:
        best = (np.inf, 0, None)
        for f in range(len(faces)):
            q, w = _closest_on_tri(p, a[f], b[f], c[f])
            d = np.linalg.norm(p - q)
            if d < best[0]:
                best = (d, f, w)
        tri_ids.append(best[1])
        barys.append(best[2])
    return np.asarray(tri_ids, dtype=np.int64), np.asarray(barys, dtype=np.float64)


def _closest_on_tri(p, a, b, c):
    # sample-free exact closest point via projection + edge clamping
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n2 = n @ n
    w1 = np.cross(p - a, ac) @ n / n2
    w2 = np.cross(ab, p - a) @ n / n2
    w = np.array([1 - w1 - w2, w1, w2])
    if np.all(w >= 0):
        return w @ np.stack([a, b, c]), w
    best = (np.inf, None, None)
    for (i, j) in ((0, 1), (1, 2), (2, 0)):
        P = [a, b, c]
        e = P[j] - P[i]
        t = np.clip((p - P[i]) @ e / (e @ e), 0, 1)
        q = P[i] + t * e
        d = np.linalg.norm(p - q)
        if d < best[0]:
            ww = np.zeros(3)
            ww[i], ww[j] = 1 - t, t
            best = (d, q, ww)
    return best[1], best[2]


def skirt_on_sphere(n_frames=10, fps=25.0, speed=0.5, n_rings=8, n_around=24, outer_radius=0.30):
    """A sphere 'body' (r = 0.15 m, centre 1 m up) moving along +X at ``speed`` m/s, and a
    skirt-like annulus whose inner ring (the waistband) rides on the sphere above its equator
    while the rest sticks out almost horizontally over nothing: it falls under gravity and drapes
    onto the moving sphere. ``n_rings * n_around`` garment vertices, none inside the body."""
    R = 0.15
    center = np.array([0.0, 1.0, 0.0])
    bv, bf, buv = uv_sphere(R, center)
    top_y = 1.0 + 0.6 * R
    r_top = np.sqrt(R**2 - (top_y - 1.0) ** 2)
    gv, gf, guv = cone_skirt(r_top, outer_radius, top_y, top_y - 0.02, n_rings=n_rings, n_around=n_around)
    ids = np.arange(n_around)
    tri, bary = closest_triangle_bary(gv[ids], bv, bf)
    # put the band exactly on the body surface (its barycentric point); the rest is outside
    gv[ids] = np.einsum("ak,akd->ad", bary, bv[bf[tri]])
    t = np.arange(n_frames) / fps
    shift = np.zeros((n_frames, 1, 3))
    shift[:, 0, 0] = speed * t
    body_frames = bv[None] + shift
    return dict(body_frames=body_frames, body_faces=bf, body_uv=buv, garment_rest=gv, garment_faces=gf,
                garment_uv=guv, attach_vertex_ids=ids, attach_body_tri=tri, attach_bary=bary, fps=fps,
                sphere_center=center[None] + shift[:, 0], sphere_radius=R)


def look_at_camera(name, center, target, f, width, height, cx=None, cy=None):
    """OpenCV camera (x right, y down, z forward) at ``center`` looking at ``target``, world Y up."""
    C = np.asarray(center, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - C
    z /= np.linalg.norm(z)
    down = np.array([0.0, -1.0, 0.0])
    x = np.cross(down, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    t = -R @ C
    K = [[f, 0.0, (width - 1) / 2 if cx is None else cx], [0.0, f, (height - 1) / 2 if cy is None else cy],
         [0.0, 0.0, 1.0]]
    return {"name": name, "width": int(width), "height": int(height), "K": K, "R": R.tolist(), "t": t.tolist()}


def ring_cameras(n, width, height=None, radius=1.6, height_m=1.3, target=(0.0, 0.95, 0.0), f_scale=1.6):
    height = width if height is None else height
    return [look_at_camera(f"cam{i:02d}", [radius * np.sin(2 * np.pi * i / n), height_m,
                                           radius * np.cos(2 * np.pi * i / n)], target, f_scale * width,
                           width, height) for i in range(n)]
