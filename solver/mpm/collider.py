"""Mesh collider (the body) and attachment: grid-side velocity projection, O(body samples).

Host side: cull body faces far from the garment and lay sample points on the kept faces so no
sample is farther than half a grid cell from its neighbours (faces larger than dx splat several).
Device side: splat sample velocity + normal with B-spline weights, then project node velocities.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .kernels import atomic_add_vec4, bspline_weights, face_interpolate, stencil_base, stencil_node, surface_velocity, xyz, xyzw
from .launch_chain import chain_wait

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})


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


def face_samples(body_x: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, dx: float, spacing: float = 0.5, lo=None, hi=None, levels=None):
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
    if levels is None:
        levels = np.clip(np.ceil(longest / (spacing * dx)).astype(np.int64), 1, MAX_LEVEL)
    else:
        levels = np.asarray(levels, dtype=np.int64)[face_ids]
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


def near_points_mask(points: np.ndarray, anchors: np.ndarray, radius: float) -> np.ndarray:
    """Boolean mask of `points` within L-inf distance `radius` of some anchor (and a few up to 2x).

    Marks the cubes (edge `radius`) holding anchors in a small occupancy array, dilates it by one
    cube and looks the points' cubes up: O(points + anchors), no tree. Used to splat only body
    samples that can reach a grid node holding garment mass during the frame.
    """
    if points.shape[0] == 0 or anchors.shape[0] == 0:
        return np.zeros(points.shape[0], dtype=bool)
    r = max(float(radius), 1e-9)
    ca = np.floor(anchors / r).astype(np.int64)
    lo = ca.min(axis=0) - 1
    span = ca.max(axis=0) - lo + 2
    if int(np.prod(span)) > 50_000_000:  # anchors spread over a huge box: sparse fallback
        offs = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij"), -1).reshape(-1, 3)
        cells = np.unique(((ca - lo)[:, None, :] + offs[None]).reshape(-1, 3), axis=0)
        keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]
        cp = np.floor(points / r).astype(np.int64) - lo
        inside = np.all((cp >= 0) & (cp < span), axis=1)
        pk = (cp[:, 0] * span[1] + cp[:, 1]) * span[2] + cp[:, 2]
        return inside & np.isin(pk, keys)
    occ = np.zeros(tuple(int(x) for x in span), dtype=bool)
    c = ca - lo
    occ[c[:, 0], c[:, 1], c[:, 2]] = True
    dil = np.zeros_like(occ)
    n0, n1, n2 = occ.shape
    for a in (-1, 0, 1):
        for b in (-1, 0, 1):
            for d in (-1, 0, 1):
                dil[max(a, 0):n0 + min(a, 0), max(b, 0):n1 + min(b, 0), max(d, 0):n2 + min(d, 0)] |= \
                    occ[max(-a, 0):n0 + min(-a, 0), max(-b, 0):n1 + min(-b, 0), max(-d, 0):n2 + min(-d, 0)]
    cp = np.floor(points / r).astype(np.int64) - lo
    inside = np.all((cp >= 0) & (cp < span), axis=1)
    out = np.zeros(points.shape[0], dtype=bool)
    q = cp[inside]
    out[inside] = dil[q[:, 0], q[:, 1], q[:, 2]]
    return out


def merge_samples(body_faces: np.ndarray, sample_face: np.ndarray, sample_bary: np.ndarray):
    """Merge samples that are the same surface point seen from several faces.

    Adjacent faces' lattices share their corners (a body vertex: ~6 faces) and, at equal level,
    their edge points, so most samples of a fine body mesh are duplicates. A duplicate splats the
    same weight and velocity at the same place; only its face normal differs. A merged sample
    therefore keeps one (face, barycentric) for its position and velocity and the list of its
    faces: weight = number of faces (with a non-degenerate normal), normal = sum of their unit
    normals, i.e. exactly the unmerged sums. Keys: a corner is its vertex id, an edge point its
    (vertex pair, quantised barycentric of the lower id), an interior point is never shared.
    Returns (face, bary, group_start (G+1,), group_faces).
    """
    s = sample_face.size
    if s == 0:
        z = np.zeros(0, np.int32)
        return z, np.zeros((0, 3), np.float32), np.zeros(1, np.int32), z
    vid = body_faces[sample_face].astype(np.int64)  # (S, 3)
    q = np.round(sample_bary.astype(np.float64) * (1 << 20)).astype(np.int64)
    nz = q > 0
    cnt = nz.sum(axis=1)
    n_v = int(body_faces.max()) + 1
    key = np.empty(s, np.int64)
    # corners: the vertex with the nonzero weight
    c = cnt == 1
    key[c] = np.take_along_axis(vid[c], np.argmax(nz[c], axis=1)[:, None], 1)[:, 0]
    # edge points: the two vertices with nonzero weight, ordered, and the lower id's weight
    e = cnt == 2
    if e.any():
        ve = np.where(nz[e], vid[e], np.iinfo(np.int64).max)
        qe = np.where(nz[e], q[e], 0)
        o = np.argsort(ve, axis=1)[:, :2]
        va = np.take_along_axis(ve, o[:, :1], 1)[:, 0]
        vb = np.take_along_axis(ve, o[:, 1:2], 1)[:, 0]
        qa = np.take_along_axis(qe, o[:, :1], 1)[:, 0]
        key[e] = n_v + ((va * n_v + vb) << 21) + qa
    # interior points (and degenerate ones): unique
    rest = ~(c | e)
    key[rest] = -1 - np.nonzero(rest)[0]
    uniq, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    by_group = np.argsort(inverse, kind="stable")
    counts = np.bincount(inverse, minlength=first.size)
    gfaces = sample_face[by_group]
    start = np.zeros(first.size + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    # order the merged samples by their first occurrence (face order, as laid): memory locality
    order = np.argsort(first, kind="stable")
    c = counts[order]
    new_start = np.zeros(first.size + 1, np.int64)
    np.cumsum(c, out=new_start[1:])
    seg = np.repeat(start[:-1][order], c) + (np.arange(int(new_start[-1])) - np.repeat(new_start[:-1], c))
    return (sample_face[first[order]].astype(np.int32), sample_bary[first[order]].astype(np.float32),
            new_start.astype(np.int32), gfaces[seg].astype(np.int32))


def face_levels(body_frames: np.ndarray, faces: np.ndarray, dx: float, spacing: float = 0.5) -> np.ndarray:
    """Lattice subdivisions per face so that spacing <= spacing*dx on every frame of the run."""
    longest = np.zeros(faces.shape[0])
    for x in body_frames:
        tri = x[faces]
        e = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 1], tri[:, 0] - tri[:, 2]], axis=1)
        np.maximum(longest, np.linalg.norm(e, axis=2).max(axis=1), out=longest)
    return np.clip(np.ceil(longest / (spacing * dx)).astype(np.int64), 1, MAX_LEVEL)


MAX_CACHED_SAMPLES = 4_000_000  # above this (huge faces at a fine dx) samples are laid per frame


class BodySamples:
    """Every collider sample of the body for a whole run, laid and merged once.

    Merging depends only on the topology (vertex ids + barycentrics), and the lattice level of a
    face is taken over all frames, so the set is fixed for the run; per frame only the samples
    near the garment are selected on the device (frame_device.FrameDevice.select: an index list,
    `active`, and its count, `n_active`). On CUDA the splat is launched over the whole set with
    the count on the device, so the captured graph stays valid from frame to frame.
    """

    def __init__(self, body_faces: np.ndarray, body_frames: np.ndarray, dx: float, device, spacing: float = 0.5):
        levels = face_levels(body_frames, body_faces, dx, spacing)
        self.total_laid = int(((levels + 1) * (levels + 2) // 2).sum())
        ids, bary = face_samples(body_frames[0], body_faces, np.arange(body_faces.shape[0], dtype=np.int32), dx, spacing, levels=levels)
        face, bary, start, gfaces = merge_samples(body_faces, ids, bary)
        self.size = int(face.size)
        self.vid = body_faces[face].astype(np.int64)
        self.bary = bary.astype(np.float64)
        self.sample_face = wp.array(face, dtype=int, device=device)
        self.sample_bary = wp.array(bary, dtype=wp.vec3, device=device)
        self.group_start = wp.array(start, dtype=int, device=device)
        self.group_faces = wp.array(gfaces, dtype=int, device=device)
        self.active = wp.zeros(max(self.size, 1), dtype=int, device=device)
        self.n_active = wp.zeros(1, dtype=int, device=device)

    @staticmethod
    def fits(body_faces: np.ndarray, body_frames: np.ndarray, dx: float, spacing: float = 0.5) -> bool:
        if body_faces.shape[0] == 0:
            return False
        levels = face_levels(body_frames[:1], body_faces, dx, spacing)
        return int(((levels + 1) * (levels + 2) // 2).sum()) <= MAX_CACHED_SAMPLES

    def positions(self, body_x: np.ndarray) -> np.ndarray:
        """(S, 3) host positions of the samples on body vertices body_x (checks and tests; the
        per-frame selection runs on the device: frame_device.FrameDevice.select)."""
        return np.einsum("gi,gij->gj", self.bary, body_x[self.vid])


# --------------------------------------------------------------------------- kernels


@wp.func
def splat_to_massed_nodes(
    b: int,
    local: wp.vec3,
    lane: int,
    lanes: int,
    dims: wp.vec3i,
    grid_mv: wp.array(dtype=wp.vec4),
    mult: float,
    vel: wp.vec3,
    nrm: wp.vec3,
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
):
    """Add (w mult vel, w mult) to col_vw and (w nrm, 0) to col_n (w: B-spline weight of the
    point at grid coordinate `local`) on this lane's stencil nodes of instance b's grid that hold
    garment mass (grid_mv's w)."""
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    for q in range(lane, 27, lanes):
        n, w, _dpos = stencil_node(b, base, fx, wts, q, dims)
        # the mass read is unconditional (node 0 off the grid): no branch between a lane's reads
        if grid_mv[wp.max(n, 0)][3] > 0.0 and n >= 0:
            atomic_add_vec4(col_vw, n, xyzw((w * mult) * vel, w * mult))
            atomic_add_vec4(col_n, n, xyzw(w * nrm, 0.0))


@wp.func
def project_on_body(v: wp.vec3, normal_sum: wp.vec3, velocity_sum: wp.vec3, ws: float,
                    body_friction: wp.array(dtype=float), instance: int) -> wp.vec3:
    """Node velocity v after the body collider (splat sums with weight ws > 0): the approaching
    normal part of v relative to the body removed, Coulomb friction on the tangential part; v
    itself where the normals cancel (a thin body part seen from both sides: no push direction)."""
    ln = wp.length(normal_sum)
    if ln < 1.0e-6 * ws:
        return v
    nrm = normal_sum / ln
    vc = velocity_sum / ws
    v_rel = v - vc
    vn = wp.dot(v_rel, nrm)
    if vn < 0.0:
        vt = v_rel - vn * nrm
        lt = wp.length(vt)
        mu = body_friction[instance]
        if lt > -mu * vn:
            vt = vt * (1.0 + mu * vn / lt)
        else:
            vt = wp.vec3(0.0)
        v_rel = vt
    return vc + v_rel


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
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
):
    """Accumulate sum w v, sum w (col_vw) and sum w n (col_n) of body sample points on instance
    b's grid.

    Only nodes that hold garment mass (P2G ran first) are written: a massless node's velocity is
    read by no particle that has mass (every node in a massive particle's stencil has mass), so
    skipping it changes nothing for the garment and saves most of the writes of a thin shell.
    """
    tid = wp.tid()
    b = tid // n_samples
    s = tid - b * n_samples
    f = body_faces[sample_face[s]]
    bc = sample_bary[s]
    a = body_x[f[0]]
    c1 = body_x[f[1]]
    c2 = body_x[f[2]]
    p = bc[0] * a + bc[1] * c1 + bc[2] * c2
    vel = surface_velocity(body_faces, body_v, sample_face[s], bc)
    nrm = wp.cross(c1 - a, c2 - a)
    ln = wp.length(nrm)
    if ln < 1.0e-20:
        return  # zero-area body face: no direction to push along
    nrm = nrm / ln
    splat_to_massed_nodes(b, (p - origin[b]) / dx, 0, 1, dims, grid_mv, 1.0, vel, nrm, col_vw, col_n)


@wp.func
def unit_face_normal(body_faces: wp.array(dtype=wp.vec3i), body_x: wp.array(dtype=wp.vec3), face: int) -> wp.vec4:
    """(unit normal, 1) of a body face, or 0 for a zero-area face (no direction to push along)."""
    f = body_faces[face]
    a = body_x[f[0]]
    nrm = wp.cross(body_x[f[1]] - a, body_x[f[2]] - a)
    ln = wp.length(nrm)
    if ln < 1.0e-20:
        return wp.vec4(0.0)
    nrm = nrm / ln
    return wp.vec4(nrm[0], nrm[1], nrm[2], 1.0)


@wp.func
def merged_normal_and_velocity(s: int, sample_face: wp.array(dtype=int), bc: wp.vec3, group_start: wp.array(dtype=int),
                               group_faces: wp.array(dtype=int), body_faces: wp.array(dtype=wp.vec3i),
                               body_x: wp.array(dtype=wp.vec3), body_v: wp.array(dtype=wp.vec3)):
    """Merged sample s: (sum of its k faces' unit normals, k) and its velocity."""
    acc = wp.vec4(0.0)
    for g in range(group_start[s], group_start[s + 1]):
        acc += unit_face_normal(body_faces, body_x, group_faces[g])
    return acc, surface_velocity(body_faces, body_v, sample_face[s], bc)


@wp.func
def splat_merged_sample(
    slot: int,
    lane: int,
    lanes: int,
    sample_face: wp.array(dtype=int),
    sample_bary: wp.array(dtype=wp.vec3),
    group_start: wp.array(dtype=int),
    group_faces: wp.array(dtype=int),
    active: wp.array(dtype=int),
    n_active: wp.array(dtype=int),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_samples: int,
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
):
    """splat_body_samples for merged samples (merge_samples): weight k, normal sum of k faces.
    Slot a of instance b (slot = b * n_samples + a) splats sample active[a] when a < n_active[0]
    (on CUDA the launch covers the whole set, so a captured graph survives the per-frame change
    of active samples)."""
    b = slot // n_samples
    a = slot - b * n_samples
    if a >= n_active[0]:
        return
    s = active[a]
    bc = sample_bary[s]
    local = (face_interpolate(body_faces, body_x, sample_face[s], bc) - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    # One pass over this lane's stencil nodes; the face normals (the costly part) are summed at
    # the first node that holds garment mass: most samples of a thin shell's box touch none.
    summed = int(0)
    mult = float(0.0)
    nrm = wp.vec3(0.0)
    vel = wp.vec3(0.0)
    for q in range(lane, 27, lanes):
        n, w, _dpos = stencil_node(b, base, fx, wts, q, dims)
        # the mass read is unconditional (node 0 off the grid): no branch between a lane's reads
        if grid_mv[wp.max(n, 0)][3] > 0.0 and n >= 0:
            if summed == 0:
                acc, vel = merged_normal_and_velocity(s, sample_face, bc, group_start, group_faces, body_faces, body_x, body_v)
                mult = acc[3]
                nrm = xyz(acc)
                summed = 1
            if mult > 0.0:
                atomic_add_vec4(col_vw, n, xyzw((w * mult) * vel, w * mult))
                atomic_add_vec4(col_n, n, xyzw(w * nrm, 0.0))


@wp.kernel
def prepare_samples(
    sample_face: wp.array(dtype=int),
    sample_bary: wp.array(dtype=wp.vec3),
    group_start: wp.array(dtype=int),
    group_faces: wp.array(dtype=int),
    active: wp.array(dtype=int),
    n_active: wp.array(dtype=int),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    sample_p: wp.array(dtype=wp.vec3),
    sample_vk: wp.array(dtype=wp.vec4),
    sample_n: wp.array(dtype=wp.vec3),
):
    """Active merged sample a at the body's current position: its point, its velocity and face
    count k (xyz, w), and the sum of its k unit face normals; the same values, in the same order
    of sums, as splat_merged_sample computes in each lane that reaches garment mass."""
    chain_wait()  # before any memory access (launch_chain)
    a = wp.tid()
    if a >= n_active[0]:
        return
    s = active[a]
    bc = sample_bary[s]
    sample_p[a] = face_interpolate(body_faces, body_x, sample_face[s], bc)
    acc, vel = merged_normal_and_velocity(s, sample_face, bc, group_start, group_faces, body_faces, body_x, body_v)
    sample_n[a] = xyz(acc)
    sample_vk[a] = xyzw(vel, acc[3])


@wp.func
def splat_prepared_sample(
    slot: int,
    lane: int,
    lanes: int,
    n_active: wp.array(dtype=int),
    sample_p: wp.array(dtype=wp.vec3),
    sample_vk: wp.array(dtype=wp.vec4),
    sample_n: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_samples: int,
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
):
    """splat_merged_sample from prepare_samples' per-sample values (SolverConfig.prepared_samples):
    the lanes of a sample read them instead of each summing the face normals again."""
    b = slot // n_samples
    a = slot - b * n_samples
    if a >= n_active[0]:
        return
    local = (sample_p[a] - origin[b]) / dx
    # read with the point, not after a mass test: one memory latency fewer before the atomics
    # (the lanes of a sample read the same 28 bytes, from cache after the first)
    vk = sample_vk[a]
    mult = vk[3]
    vel = xyz(vk)
    nrm = sample_n[a]
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    for q in range(lane, 27, lanes):
        n, w, _dpos = stencil_node(b, base, fx, wts, q, dims)
        # the mass read is unconditional (node 0 off the grid): no branch between a lane's reads
        if grid_mv[wp.max(n, 0)][3] > 0.0 and n >= 0:
            if mult > 0.0:
                atomic_add_vec4(col_vw, n, xyzw((w * mult) * vel, w * mult))
                atomic_add_vec4(col_n, n, xyzw(w * nrm, 0.0))


@wp.func
def splat_attached_vertex(
    slot: int,
    lane: int,
    lanes: int,
    x: wp.array(dtype=wp.vec3),
    vertex_mass: wp.array(dtype=float),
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
    att_vw: wp.array(dtype=wp.vec4),
):
    """Nodes in an attached vertex's stencil collect the body velocity at that vertex, weighted by
    the vertex's mass share of the node (att_vw: xyz sum w m v, w sum w m; so update_nodes can
    tell band nodes from cloth nodes). slot = b * n_att + attachment."""
    b = slot // n_att
    a = slot - b * n_att
    vel = surface_velocity(body_faces, body_v, att_tri[a], att_bary[a])
    p = b * n_verts + att_vertex[a]
    m = vertex_mass[p]
    local = (x[p] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    for q in range(lane, 27, lanes):
        n, w, _dpos = stencil_node(b, base, fx, wts, q, dims)
        if n >= 0:
            atomic_add_vec4(att_vw, n, xyzw((w * m) * vel, w * m))


@wp.kernel
def splat_body(
    sample_face: wp.array(dtype=int),
    sample_bary: wp.array(dtype=wp.vec3),
    group_start: wp.array(dtype=int),
    group_faces: wp.array(dtype=int),
    active: wp.array(dtype=int),
    n_active: wp.array(dtype=int),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_samples: int,
    n_sample_slots: int,
    x: wp.array(dtype=wp.vec3),
    vertex_mass: wp.array(dtype=float),
    att_vertex: wp.array(dtype=int),
    att_tri: wp.array(dtype=int),
    att_bary: wp.array(dtype=wp.vec3),
    n_verts: int,
    n_att: int,
    lanes: int,
    prepared: int,
    sample_p: wp.array(dtype=wp.vec3),
    sample_vk: wp.array(dtype=wp.vec4),
    sample_n: wp.array(dtype=wp.vec3),
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
    att_vw: wp.array(dtype=wp.vec4),
):
    """Both body splats in one launch (one kernel boundary less a substep): slots below
    n_sample_slots (B x n_samples, or 0) are merged collider samples, the rest (B x n_att)
    attached vertices; `lanes` threads share a slot's 27-node scatter. With `prepared`, the
    samples' points, velocities and normals come from prepare_samples."""
    chain_wait()  # before any memory access (launch_chain)
    tid = wp.tid()
    slot = tid // lanes
    lane = tid - slot * lanes
    if slot < n_sample_slots and prepared != 0:
        splat_prepared_sample(slot, lane, lanes, n_active, sample_p, sample_vk, sample_n, origin, dims, dx, n_samples, grid_mv,
                              col_vw, col_n)
    elif slot < n_sample_slots:
        splat_merged_sample(slot, lane, lanes, sample_face, sample_bary, group_start, group_faces, active, n_active, body_faces,
                            body_x, body_v, origin, dims, dx, n_samples, grid_mv, col_vw, col_n)
    else:
        splat_attached_vertex(slot - n_sample_slots, lane, lanes, x, vertex_mass, att_vertex, att_tri, att_bary, body_faces, body_v,
                              origin, dims, dx, n_verts, n_att, att_vw)


@wp.func
def inside_depth(mesh: wp.uint64, p: wp.vec3, max_dist: float) -> float:
    """Depth of p inside the body mesh (0 outside); winding number, robust to self-overlap."""
    q = wp.mesh_query_point_sign_winding_number(mesh, p, max_dist)
    d = float(0.0)
    if q.result and q.sign < 0.0:
        cp = wp.mesh_eval_position(mesh, q.face, q.u, q.v)
        d = wp.length(cp - p)
    return d


@wp.kernel
def penetration_depth(
    mesh: wp.uint64,
    x: wp.array(dtype=wp.vec3),
    max_dist: float,
    depth: wp.array(dtype=float),
):
    """Depth of each point inside the body mesh (0 outside): inside_depth."""
    p = wp.tid()
    depth[p] = inside_depth(mesh, x[p], max_dist)


def _planar(points: np.ndarray) -> np.ndarray:
    """(..., 3) points as a contiguous (3, n) array: numpy reduces a contiguous row many times
    faster than a stride-3 column (min over axis 0 of a 10k x 3 float32 array: 0.38 ms against
    0.015 for the copy and the row reductions), which simulate_garment does every frame."""
    return np.ascontiguousarray(points.reshape(-1, 3).T)


def max_speed(v: np.ndarray) -> float:
    if v.size == 0:
        return 0.0
    t = _planar(v)
    return float(math.sqrt(np.max(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])))


def point_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) float64 (..., 3) of points (..., n, 3) over their n axis (the same values as
    points.min(axis=-2), points.max(axis=-2), without the slow strided reduction)."""
    lead = points.shape[:-2]
    t = np.ascontiguousarray(np.moveaxis(points.reshape(-1, points.shape[-2], 3), -1, -2))  # (m, 3, n)
    return (t.min(axis=-1).astype(np.float64).reshape(*lead, 3), t.max(axis=-1).astype(np.float64).reshape(*lead, 3))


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
