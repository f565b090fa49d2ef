"""Mesh collider (the body) and attachment: grid-side velocity projection, O(body samples).

Host side: cull body faces far from the garment and lay sample points on the kept faces so no
sample is farther than half a grid cell from its neighbours (faces larger than dx splat several).
Device side: splat sample velocity + normal with B-spline weights, then project node velocities.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .kernels import bspline_weight, node_index, stencil_base


# --------------------------------------------------------------------------- host helpers


def cull_faces(body_x0: np.ndarray, body_x1: np.ndarray, faces: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Indices of body faces whose box over a frame interval touches the box [lo, hi]."""
    if faces.shape[0] == 0:
        return np.zeros(0, dtype=np.int32)
    tri0 = body_x0[faces]
    tri1 = body_x1[faces]
    fmin = np.minimum(tri0.min(axis=1), tri1.min(axis=1))
    fmax = np.maximum(tri0.max(axis=1), tri1.max(axis=1))
    keep = np.all(fmax >= lo, axis=1) & np.all(fmin <= hi, axis=1)
    return np.nonzero(keep)[0].astype(np.int32)


_BARY_CACHE: dict[int, np.ndarray] = {}


def _bary_lattice(n: int) -> np.ndarray:
    """Barycentric points of an n-subdivided triangle (vertices, edge points and interior)."""
    if n not in _BARY_CACHE:
        pts = [(i / n, j / n, 1.0 - (i + j) / n) for i in range(n + 1) for j in range(n + 1 - i)]
        _BARY_CACHE[n] = np.asarray(pts, dtype=np.float32)
    return _BARY_CACHE[n]


MAX_LEVEL = 1024  # lattice subdivisions per face edge (a 10 m face at dx = 2 cm)


def face_samples(body_x: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, dx: float, spacing: float = 0.5, lo=None, hi=None):
    """(face id, barycentric) samples with spacing <= spacing*dx along every edge.

    Every face gets at least its corners and edge midpoints' lattice (n >= 1). Samples outside
    the box [lo, hi] (when given) are dropped, so a floor far larger than the garment costs only
    the part near it.
    """
    if face_ids.size == 0:
        return np.zeros(0, dtype=np.int32), np.zeros((0, 3), dtype=np.float32)
    tri = body_x[faces[face_ids]]
    edges = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1)
    longest = np.linalg.norm(edges, axis=2).max(axis=1)
    levels = np.clip(np.ceil(longest / (spacing * dx)).astype(np.int64), 1, MAX_LEVEL)
    ids_out, bary_out = [], []
    for n in np.unique(levels):
        sel = np.nonzero(levels == n)[0]
        lat = _bary_lattice(int(n))
        for chunk in np.array_split(sel, max(1, sel.size * lat.shape[0] // 4_000_000 + 1)):
            ids = np.repeat(chunk, lat.shape[0])
            bary = np.tile(lat, (chunk.size, 1))
            if lo is not None:
                t = tri[ids]
                p = bary[:, 0, None] * t[:, 0] + bary[:, 1, None] * t[:, 1] + bary[:, 2, None] * t[:, 2]
                keep = np.all((p >= lo) & (p <= hi), axis=1)
                ids, bary = ids[keep], bary[keep]
            ids_out.append(face_ids[ids])
            bary_out.append(bary)
    return np.concatenate(ids_out).astype(np.int32), np.concatenate(bary_out).astype(np.float32)


# --------------------------------------------------------------------------- kernels


@wp.kernel
def advance_body(body_x: wp.array(dtype=wp.vec3), body_v: wp.array(dtype=wp.vec3), dt: float):
    """Body positions move linearly inside a frame: x += dt v, v = frame difference * fps."""
    i = wp.tid()
    body_x[i] = body_x[i] + dt * body_v[i]


@wp.kernel
def splat_body_samples(
    sample_face: wp.array(dtype=int),
    sample_bary: wp.array(dtype=wp.vec3),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_samples: int,
    weight_sum: wp.array(dtype=float),
    velocity_sum: wp.array(dtype=wp.vec3),
    normal_sum: wp.array(dtype=wp.vec3),
):
    """Accumulate sum w, sum w v, sum w n of body sample points on instance b's grid."""
    tid = wp.tid()
    b = tid // n_samples
    s = tid - b * n_samples
    f = body_faces[sample_face[s]]
    bc = sample_bary[s]
    a = body_x[f[0]]
    c1 = body_x[f[1]]
    c2 = body_x[f[2]]
    p = bc[0] * a + bc[1] * c1 + bc[2] * c2
    vel = bc[0] * body_v[f[0]] + bc[1] * body_v[f[1]] + bc[2] * body_v[f[2]]
    nrm = wp.cross(c1 - a, c2 - a)
    ln = wp.length(nrm)
    if ln < 1.0e-20:
        return  # zero-area body face: no direction to push along
    nrm = nrm / ln
    local = (p - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                n = node_index(b, base, i, j, k, dims)
                if n >= 0:
                    w = bspline_weight(fx[0], i) * bspline_weight(fx[1], j) * bspline_weight(fx[2], k)
                    wp.atomic_add(weight_sum, n, w)
                    wp.atomic_add(velocity_sum, n, w * vel)
                    wp.atomic_add(normal_sum, n, w * nrm)


@wp.kernel
def project_collider(
    weight_sum: wp.array(dtype=float),
    velocity_sum: wp.array(dtype=wp.vec3),
    normal_sum: wp.array(dtype=wp.vec3),
    body_friction: wp.array(dtype=float),
    nodes_per_instance: int,
    grid_v: wp.array(dtype=wp.vec3),
):
    """Remove the approaching normal part of the velocity relative to the body; Coulomb friction."""
    n = wp.tid()
    ws = weight_sum[n]
    if ws <= 0.0:
        return
    ns = normal_sum[n]
    ln = wp.length(ns)
    if ln < 1.0e-6 * ws:
        return  # normals cancel (thin body part seen from both sides): no defined push direction
    nrm = ns / ln
    vc = velocity_sum[n] / ws
    v_rel = grid_v[n] - vc
    vn = wp.dot(v_rel, nrm)
    if vn < 0.0:
        vt = v_rel - vn * nrm
        lt = wp.length(vt)
        mu = body_friction[n // nodes_per_instance]
        if lt > -mu * vn:
            vt = vt * (1.0 + mu * vn / lt)
        else:
            vt = wp.vec3(0.0)
        v_rel = vt
    grid_v[n] = vc + v_rel


@wp.kernel
def splat_attachment(
    x: wp.array(dtype=wp.vec3),
    att_vertex: wp.array(dtype=int),
    att_tri: wp.array(dtype=int),
    att_bary: wp.array(dtype=wp.vec3),
    body_faces: wp.array(dtype=wp.vec3i),
    body_v: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_verts: int,
    n_att: int,
    att_weight: wp.array(dtype=float),
    att_velocity: wp.array(dtype=wp.vec3),
):
    """Nodes in an attached vertex's stencil collect the body velocity at that vertex."""
    tid = wp.tid()
    b = tid // n_att
    a = tid - b * n_att
    f = body_faces[att_tri[a]]
    bc = att_bary[a]
    vel = bc[0] * body_v[f[0]] + bc[1] * body_v[f[1]] + bc[2] * body_v[f[2]]
    local = (x[b * n_verts + att_vertex[a]] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                n = node_index(b, base, i, j, k, dims)
                if n >= 0:
                    w = bspline_weight(fx[0], i) * bspline_weight(fx[1], j) * bspline_weight(fx[2], k)
                    wp.atomic_add(att_weight, n, w)
                    wp.atomic_add(att_velocity, n, w * vel)


@wp.kernel
def apply_attachment(att_weight: wp.array(dtype=float), att_velocity: wp.array(dtype=wp.vec3), grid_v: wp.array(dtype=wp.vec3)):
    """Touched nodes take the prescribed body velocity (weighted mean where stencils overlap)."""
    n = wp.tid()
    w = att_weight[n]
    if w > 0.0:
        grid_v[n] = att_velocity[n] / w


@wp.kernel
def follow_attachment(
    att_vertex: wp.array(dtype=int),
    att_tri: wp.array(dtype=int),
    att_bary: wp.array(dtype=wp.vec3),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    dt: float,
    n_verts: int,
    n_att: int,
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
):
    """Attached vertices ride their body triangle: position at the end of the step, body velocity."""
    tid = wp.tid()
    b = tid // n_att
    a = tid - b * n_att
    f = body_faces[att_tri[a]]
    bc = att_bary[a]
    vel = bc[0] * body_v[f[0]] + bc[1] * body_v[f[1]] + bc[2] * body_v[f[2]]
    pos = bc[0] * body_x[f[0]] + bc[1] * body_x[f[1]] + bc[2] * body_x[f[2]]
    p = b * n_verts + att_vertex[a]
    x_out[p] = pos + dt * vel
    v_out[p] = vel


@wp.kernel
def penetration_depth(
    mesh: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    max_dist: float,
    depth: wp.array(dtype=float),
):
    """Depth of each point inside the body mesh (0 outside); winding number, robust to self-overlap."""
    p = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh, x[p], max_dist)
    d = float(0.0)
    if q.result and q.sign < 0.0:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = wp.length(cp - x[p])
    depth[p] = d


def max_speed(v: np.ndarray) -> float:
    if v.size == 0:
        return 0.0
    return float(math.sqrt(np.max(np.einsum("...i,...i->...", v, v))))


@wp.kernel
def push_out_of_body(
    mesh: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    offset: float,
    x_out: wp.array(dtype=wp.vec3),
    moved: wp.array(dtype=int),
):
    """Start-up fix for a garment given inside the body: move an inside point to its closest
    surface point plus `offset` outwards (along closest point - point, so winding is irrelevant)."""
    p = wp.tid()
    q = wp.mesh_query_point_sign_winding_number(mesh, x[p], 1.0e6)
    x_out[p] = x[p]
    if q.result and q.sign < 0.0:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = cp - x[p]
        ln = wp.length(d)
        if ln > 1.0e-9:
            x_out[p] = cp + d * (offset / ln)
            wp.atomic_add(moved, 0, 1)
