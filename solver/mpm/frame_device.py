"""Per-frame work of simulate_garment on the device (same code for CPU and CUDA).

Before the substeps of a frame:
  * body state: the frame's start and end body vertices live on the device in float64; one
    kernel derives the float32 collider inputs (start positions, frame velocity), the depth
    probe's points (end positions), the body's top speed and the top speed over the vertices of
    the faces that can reach the garment's grids this frame (the face cull, same float64 test as
    the former numpy `collider.cull_faces`). Three float64 numbers come back (the step count
    needs them on the host).
  * collider sample selection (`BodySamples`, the run's merged set): sample world positions, the
    box test and the near-garment test (an occupancy grid of the garment's particles, cube
    edge a third of the radius, dilated by three cubes), listed in `active` in the same launch
    (one atomic a warp: ascending within a warp on CUDA, ascending throughout on the CPU), no
    host work.
After the substeps, both queued by the host behind the substeps it has just launched, so that
their host calls overlap the device's work:
  * one read-back of the garment state with the fault bits and the sample counts
    (`queue_state_read`; `take_state` waits for that copy alone).
  * success checks of that state: non-finite flag, max edge stretch over the judged edges
    (float64 ratio of the float32 length, as the numpy check did) and the deepest non-attached
    vertex inside the body (winding number), reduced per instance on the device
    (`launch_checks`). They are queued after the read-back, so the depth query (0.37 ms a frame
    on an H100) runs while the host takes the state and sets up the next frame, and they come
    back a frame later without a wait of their own (`collect_checks`). Their buffers alternate
    by frame (CHECK_SLOTS).
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from .collider import inside_depth
from .kernels import face_interpolate

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})

MAX_OCC_CELLS = 4_000_000  # occupancy grid cap; beyond it the cube edge grows (still conservative)
# The near-garment test dilates the garment's occupancy by `radius` in cubes of radius / this: it
# keeps every point within the radius and none beyond about radius * (1 + 1/this) (1: up to twice
# the radius, which kept 1.3x the samples of 3 on the bench dress; the splat's cost follows
# them). Boxes too large for MAX_OCC_CELLS get coarser cubes and so a looser bound.
OCC_CUBES_PER_RADIUS = 3

# layout of the per-frame pre-substep read (float64)
PRE_TRAVEL2, PRE_VBODY2, PRE_FACES, PRE_SIZE = 0, 1, 2, 3
# buffers of the success checks, used by frame in turn: a frame's checks are collected after the
# read-back of the next frame, and the pipelined loop has queued the frame after that by then
CHECK_SLOTS = 3


# --------------------------------------------------------------------------- kernels: body + cull


@wp.kernel
def frame_box(
    origin: wp.array(dtype=wp.vec3),
    n_inst: int,
    top: wp.vec3d,
    reach: wp.float64,
    box: wp.array(dtype=wp.vec3d),
):
    """Union of the instances' grid boxes padded by reach: box[0] = lo, box[1] = hi (float64,
    the arithmetic of the former host code: lo = origin - reach, hi = origin + (dims - 1) dx + reach)."""
    lo = wp.vec3d(wp.float64(1.0e300), wp.float64(1.0e300), wp.float64(1.0e300))
    hi = wp.vec3d(wp.float64(-1.0e300), wp.float64(-1.0e300), wp.float64(-1.0e300))
    for b in range(n_inst):
        o = origin[b]
        for c in range(3):
            oc = wp.float64(o[c])
            lo[c] = wp.min(lo[c], oc)
            hi[c] = wp.max(hi[c], oc + top[c])
    for c in range(3):
        lo[c] = lo[c] - reach
        hi[c] = hi[c] + reach
    box[0] = lo
    box[1] = hi


@wp.kernel
def cull_faces_device(
    faces: wp.array(dtype=wp.vec3i),
    x0: wp.array(dtype=wp.vec3d),
    x1: wp.array(dtype=wp.vec3d),
    box: wp.array(dtype=wp.vec3d),
    used_vertex: wp.array(dtype=int),
    pre: wp.array(dtype=wp.float64),
):
    """Faces whose box over the frame (start and end corners) touches `box`: mark their vertices
    and count them (collider.cull_faces' test, float64)."""
    f = wp.tid()
    t = faces[f]
    lo = box[0]
    hi = box[1]
    keep = int(1)
    for c in range(3):
        mn = wp.min(wp.min(wp.min(x0[t[0]][c], x0[t[1]][c]), x0[t[2]][c]), wp.min(wp.min(x1[t[0]][c], x1[t[1]][c]), x1[t[2]][c]))
        mx = wp.max(wp.max(wp.max(x0[t[0]][c], x0[t[1]][c]), x0[t[2]][c]), wp.max(wp.max(x1[t[0]][c], x1[t[1]][c]), x1[t[2]][c]))
        if mx < lo[c] or mn > hi[c]:
            keep = 0
    if keep == 1:
        used_vertex[t[0]] = 1
        used_vertex[t[1]] = 1
        used_vertex[t[2]] = 1
        wp.atomic_add(pre, PRE_FACES, wp.float64(1.0))


@wp.kernel
def body_vertices_device(
    x0: wp.array(dtype=wp.vec3d),
    x1: wp.array(dtype=wp.vec3d),
    fps: wp.float64,
    used_vertex: wp.array(dtype=int),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    end_x: wp.array(dtype=wp.vec3),
    write_end: int,
    pre: wp.array(dtype=wp.float64),
):
    """Collider inputs of the frame (float32 start position and (x1 - x0) fps, rounded from
    float64 as numpy's astype did), the probe's end positions, and the squared top speeds: all
    vertices (travel) and the culled faces' vertices (v_body). Clears used_vertex."""
    i = wp.tid()
    a = x0[i]
    e = x1[i]
    v = (e - a) * fps
    body_x[i] = wp.vec3(wp.float32(a[0]), wp.float32(a[1]), wp.float32(a[2]))
    body_v[i] = wp.vec3(wp.float32(v[0]), wp.float32(v[1]), wp.float32(v[2]))
    if write_end != 0:
        end_x[i] = wp.vec3(wp.float32(e[0]), wp.float32(e[1]), wp.float32(e[2]))
    s0 = v[0] * v[0]
    s1 = v[1] * v[1]
    s2 = v[2] * v[2]
    s = (s0 + s1) + s2
    wp.atomic_max(pre, PRE_TRAVEL2, s)
    if used_vertex[i] != 0:
        wp.atomic_max(pre, PRE_VBODY2, s)
        used_vertex[i] = 0


# --------------------------------------------------------------------------- kernels: sample selection


@wp.func
def occ_cell(p: wp.vec3, lo: wp.vec3, inv_c: float, span: wp.vec3i) -> int:
    """Flat occupancy cell of p, or -1 outside the occupancy grid."""
    q = (p - lo) * inv_c
    i = int(wp.floor(q[0]))
    j = int(wp.floor(q[1]))
    k = int(wp.floor(q[2]))
    if i < 0 or j < 0 or k < 0 or i >= span[0] or j >= span[1] or k >= span[2]:
        return -1
    return (i * span[1] + j) * span[2] + k


@wp.kernel
def mark_anchors(
    x: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    n_verts: int,
    n_tris: int,
    n_vert_total: int,
    lo: wp.vec3,
    inv_c: float,
    span: wp.vec3i,
    occ: wp.array(dtype=int),
):
    """Occupancy of the garment's particles: vertices (first B*V threads), element centroids."""
    tid = wp.tid()
    p = wp.vec3(0.0)
    if tid < n_vert_total:
        p = x[tid]
    else:
        e = tid - n_vert_total
        b = e // n_tris
        f = faces[e - b * n_tris]
        o = b * n_verts
        p = (x[o + f[0]] + x[o + f[1]] + x[o + f[2]]) / 3.0
    q = (p - lo) * inv_c
    # clamp: an anchor always lands in the grid (its cube is >= the dilation from the border)
    i = wp.clamp(int(wp.floor(q[0])), 0, span[0] - 1)
    j = wp.clamp(int(wp.floor(q[1])), 0, span[1] - 1)
    k = wp.clamp(int(wp.floor(q[2])), 0, span[2] - 1)
    occ[(i * span[1] + j) * span[2] + k] = 1


@wp.kernel
def dilate_along_axis(src: wp.array(dtype=int), span: wp.vec3i, axis: int, reach: int, dst: wp.array(dtype=int)):
    """dst = src dilated by `reach` cubes along one axis; three passes (x, y, z) dilate by a
    (2 reach + 1)^3 block at 3 (2 reach + 1) reads a cube instead of its volume."""
    c = wp.tid()
    i = c // (span[1] * span[2])
    r = c - i * span[1] * span[2]
    j = r // span[2]
    k = r - j * span[2]
    at = wp.where(axis == 0, i, wp.where(axis == 1, j, k))
    size = wp.where(axis == 0, span[0], wp.where(axis == 1, span[1], span[2]))
    stride = wp.where(axis == 0, span[1] * span[2], wp.where(axis == 1, span[2], 1))
    lo = wp.max(at - reach, 0) - at
    hi = wp.min(at + reach, size - 1) - at
    hit = int(0)
    for d in range(lo, hi + 1):
        hit = hit | src[c + d * stride]
    dst[c] = hit


# Slot of a kept item in a compacted list: one atomic a warp on CUDA (its kept threads take
# consecutive slots in thread order, warps in the order they reach the atomic), one a kept item on
# the CPU, where threads run in turn, so the list is in ascending order there. Every thread of
# the launch must call it once (the warp's ballot), kept or not.
_COMPACT_SLOT = """
#if defined(__CUDA_ARCH__)
    const unsigned int mask = __activemask();
    const unsigned int kept = __ballot_sync(mask, keep != 0);
    const int lane = threadIdx.x & 31;
    const int leader = __ffs(mask) - 1;
    int base = 0;
    if (lane == leader && kept != 0u)
        base = atomicAdd(wp::address(counter, 0), __popc(kept));
    base = __shfl_sync(mask, base, leader);
    return keep != 0 ? base + __popc(kept & ((1u << lane) - 1u)) : -1;
#else
    return keep != 0 ? wp::atomic_add(counter, 0, 1) : -1;
#endif
"""


@wp.func_native(_COMPACT_SLOT)
def compact_slot(keep: int, counter: wp.array(dtype=int)) -> int:
    """counter[0]++ for a kept item, returning its slot; -1 for the others."""
    ...


@wp.kernel
def select_samples(
    sample_face: wp.array(dtype=int),
    sample_bary: wp.array(dtype=wp.vec3),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    box: wp.array(dtype=wp.vec3d),
    pad: wp.float64,
    use_near: int,
    dil: wp.array(dtype=int),
    occ_lo: wp.vec3,
    inv_c: float,
    span: wp.vec3i,
    active: wp.array(dtype=int),
    n_active: wp.array(dtype=int),
    counts: wp.array(dtype=int),
):
    """Sample s (at the frame's start) is active when it lies in box +- pad and (use_near) in a
    dilated occupied cube: listed in active[:n_active[0]] (compact_slot); counts[1] += box hits."""
    s = wp.tid()
    p = face_interpolate(body_faces, body_x, sample_face[s], sample_bary[s])
    lo = box[0]
    hi = box[1]
    k = int(1)
    for c in range(3):
        pc = wp.float64(p[c])
        if pc < lo[c] - pad or pc > hi[c] + pad:
            k = 0
    if k == 1:
        wp.atomic_add(counts, 1, 1)
        if use_near != 0:
            cell = occ_cell(p, occ_lo, inv_c, span)
            if cell < 0:
                k = 0
            elif dil[cell] == 0:
                k = 0
    slot = compact_slot(k, n_active)
    if slot >= 0:
        active[slot] = s


# --------------------------------------------------------------------------- kernels: checks


@wp.kernel
def vertex_checks(
    x: wp.array(dtype=wp.vec3),
    n_verts: int,
    attached: wp.array(dtype=int),
    mesh: wp.uint64,
    do_depth: int,
    max_dist: float,
    depth: wp.array(dtype=float),
    depth_max: wp.array(dtype=float),
    nonfinite: wp.array(dtype=int),
):
    """Per vertex: non-finite flag and depth inside the body (winding number, as
    collider.penetration_depth; attached vertices count 0), max per instance."""
    p = wp.tid()
    b = p // n_verts
    q = x[p]
    if not (wp.isfinite(q[0]) and wp.isfinite(q[1]) and wp.isfinite(q[2])):
        nonfinite[b] = 1
    d = float(0.0)
    if do_depth != 0 and attached[p - b * n_verts] == 0:
        d = inside_depth(mesh, q, max_dist)
        wp.atomic_max(depth_max, b, d)
    depth[p] = d


@wp.kernel
def edge_checks(
    x: wp.array(dtype=wp.vec3),
    edges: wp.array(dtype=wp.vec2i),
    rest_len: wp.array(dtype=wp.float64),
    n_verts: int,
    n_edges: int,
    stretch_max: wp.array(dtype=wp.float64),
):
    """Max over the judged edges with rest length > 1e-9 of |x_a - x_b| / rest: the length in
    float32 as numpy's norm of float32 rows ((d0^2 + d1^2) + d2^2, then sqrt), the ratio in float64."""
    tid = wp.tid()
    b = tid // n_edges
    e = tid - b * n_edges
    rl = rest_len[tid]
    if rl > wp.float64(1.0e-9):
        ed = edges[e]
        d = x[b * n_verts + ed[0]] - x[b * n_verts + ed[1]]
        s0 = d[0] * d[0]
        s1 = d[1] * d[1]
        s2 = d[2] * d[2]
        cur = wp.sqrt((s0 + s1) + s2)
        wp.atomic_max(stretch_max, b, wp.float64(cur) / rl)


@wp.kernel
def pack_state(
    n_inst: int,
    fault: wp.array(dtype=int),
    n_active: wp.array(dtype=int),
    counts: wp.array(dtype=int),
    out: wp.array(dtype=wp.float64),
):
    """One float64 record of a step: [faults (B), active samples, box samples]; resets the
    faults (solver.read_faults' reset) and the sample counts for the next frame's selection
    (the step's splats have read them)."""
    for b in range(n_inst):
        out[b] = wp.float64(fault[b])
        fault[b] = 0
    out[n_inst] = wp.float64(n_active[0])
    out[n_inst + 1] = wp.float64(counts[1])
    n_active[0] = 0
    counts[0] = 0
    counts[1] = 0


@wp.kernel
def pack_checks(
    n_inst: int,
    stretch_max: wp.array(dtype=wp.float64),
    depth_max: wp.array(dtype=float),
    nonfinite: wp.array(dtype=int),
    out: wp.array(dtype=wp.float64),
):
    """One float64 record of a frame's checks: [stretch (B), depth (B), non-finite (B)]; resets
    the accumulators."""
    for b in range(n_inst):
        out[b] = stretch_max[b]
        out[n_inst + b] = wp.float64(depth_max[b])
        out[2 * n_inst + b] = wp.float64(nonfinite[b])
        stretch_max[b] = wp.float64(-1.0)
        depth_max[b] = 0.0
        nonfinite[b] = 0


# --------------------------------------------------------------------------- host drivers


def occupancy_cube(extent: np.ndarray, radius: float, per_radius: int = OCC_CUBES_PER_RADIUS):
    """(cube edge c, span (3,), reach) of the occupancy grid over a box of this extent: c is
    radius / per_radius (+0.1 %: float32 cube indices), or larger where the grid would exceed
    MAX_OCC_CELLS; reach = ceil(radius / c) cubes of dilation cover the radius (per_radius, or
    fewer for coarsened cubes); span holds the anchors' cubes plus `reach` on each side."""
    ext = np.maximum(np.asarray(extent, dtype=np.float64), 0.0)
    r = max(float(radius), 1e-9)
    c = r / per_radius * 1.001
    span = np.floor(ext / c).astype(np.int64) + 2 * per_radius + 1
    cells = int(np.prod(span))
    reach = per_radius
    if cells > MAX_OCC_CELLS:  # a huge box: coarser cubes (keeps a superset)
        c *= (cells / MAX_OCC_CELLS) ** (1.0 / 3.0) * 1.01
        reach = max(1, math.ceil(r / c))
        span = np.floor(ext / c).astype(np.int64) + 2 * reach + 1
    return c, span, reach


class BodyFrames:
    """The body's frames on the device in float64 (all of them when small, else two at a time)."""

    MAX_RESIDENT_BYTES = 64 << 20

    def __init__(self, frames: np.ndarray, device):
        self.frames = frames
        self.device = device
        self.n_v = frames.shape[1]
        self.resident = frames.nbytes <= self.MAX_RESIDENT_BYTES
        if self.n_v == 0:
            return
        if self.resident:
            self.all = wp.array(np.ascontiguousarray(frames.reshape(-1, 3)), dtype=wp.vec3d, device=device)
        else:
            self.slots = [wp.zeros(self.n_v, dtype=wp.vec3d, device=device) for _ in range(2)]
            self.slot_frame = [-1, -1]

    def get(self, n: int) -> wp.array:
        if self.resident:
            return self.all[n * self.n_v:(n + 1) * self.n_v]
        for s in range(2):
            if self.slot_frame[s] == n:
                return self.slots[s]
        s = n % 2
        self.slots[s].assign(np.ascontiguousarray(self.frames[n]))
        self.slot_frame[s] = n
        return self.slots[s]


class FrameDevice:
    """Device buffers and launches of simulate_garment's per-frame work (see the module doc)."""

    def __init__(self, model, frames: np.ndarray, device, probe, check_depth: bool, attached: np.ndarray,
                 judged_edges: np.ndarray, judged_rest: np.ndarray):
        self.model = model
        self.device = device
        self.cuda = wp.get_device(device).is_cuda
        self.body = BodyFrames(frames, device)
        b, nv = model.n_instances, model.n_verts
        self.b, self.nv = b, nv
        nbv = frames.shape[1]
        self.used_vertex = wp.zeros(max(nbv, 1), dtype=int, device=device)
        self.box = wp.zeros(2, dtype=wp.vec3d, device=device)
        self.pre = wp.zeros(PRE_SIZE, dtype=wp.float64, device=device)
        # by frame parity (a pipelined loop queues a frame's set-up before taking the last one's)
        self.pre_host = [wp.zeros(PRE_SIZE, dtype=wp.float64, device="cpu", pinned=self.cuda) for _ in range(2)]
        self.pre_done = [wp.Event(device) if self.cuda else None for _ in range(2)]
        # checks
        self.probe = probe
        self.do_depth = bool(check_depth and probe.enabled)
        self.attached = wp.array(attached.astype(np.int32), dtype=int, device=device)
        # CHECK_SLOTS of each buffer that a frame's checks fill, by frame: the checks of a frame's
        # result are launched before the host has collected those of the frame before (and, in the
        # pipelined loop, of the two frames before)
        self.depth = [wp.zeros(max(b * nv, 1), dtype=float, device=device) for _ in range(CHECK_SLOTS)]
        self.depth_max = wp.zeros(b, dtype=float, device=device)
        self.nonfinite = wp.zeros(b, dtype=int, device=device)
        self.stretch_max = wp.full(b, -1.0, dtype=wp.float64, device=device)
        self.n_judged = int(judged_edges.shape[0])
        self.any_valid = (judged_rest > 1e-9).any(axis=1) if self.n_judged else np.zeros(b, dtype=bool)
        if self.n_judged:
            self.edges = wp.array(judged_edges.astype(np.int32), dtype=wp.vec2i, device=device)
            self.rest = wp.array(np.ascontiguousarray(judged_rest, dtype=np.float64).reshape(-1), dtype=wp.float64, device=device)
        self.counts = wp.zeros(2, dtype=int, device=device)  # [0 (the active count lives in BodySamples.n_active), box samples]
        self.state_out = wp.zeros(b + 2, dtype=wp.float64, device=device)  # [faults (B), active samples, box samples]
        self.checks_out = wp.zeros(3 * b, dtype=wp.float64, device=device)  # [stretch (B), depth (B), non-finite (B)]
        self.checks_host = [wp.zeros(3 * b, dtype=wp.float64, device="cpu", pinned=self.cuda) for _ in range(CHECK_SLOTS)]
        # CPU: a copy has finished when it returns
        self.checks_done = [wp.Event(device) if self.cuda else None for _ in range(CHECK_SLOTS)]
        # the read-back of a step's result, by the parity of the frame it reaches
        self.state_host = [wp.zeros(b + 2, dtype=wp.float64, device="cpu", pinned=self.cuda) for _ in range(2)]
        self.state_done = [wp.Event(device) if self.cuda else None for _ in range(2)]
        self.x_host = [wp.zeros(b * nv, dtype=wp.vec3, device="cpu", pinned=self.cuda) for _ in range(2)]
        self.v_host = [wp.zeros(b * nv, dtype=wp.vec3, device="cpu", pinned=self.cuda) for _ in range(2)]
        # sample selection: the active count (BodySamples.n_active, from the first select) and
        # the occupancy buffers (allocated on first use)
        self.n_active = self.counts
        self.occ = None
        self.dil = None

    # ------------------------------------------------------------------ before the substeps

    def queue_body_frame(self, n: int, origin: wp.array, top: np.ndarray, reach: float, fps: float, control, end_points):
        """Frame n -> n+1: collider inputs into control, probe points, face cull, queued on the
        device; take_body_frame(n) returns their three numbers."""
        dev = self.device
        self.pre.zero_()
        wp.launch(frame_box, dim=1, inputs=[origin, self.b, wp.vec3d(*(float(t) for t in top)), wp.float64(reach), self.box], device=dev)
        if self.body.n_v == 0:
            return
        x0, x1 = self.body.get(n), self.body.get(n + 1)
        m = self.model
        if m.n_body_faces:
            wp.launch(cull_faces_device, dim=m.n_body_faces, inputs=[m.body_faces, x0, x1, self.box, self.used_vertex, self.pre],
                      device=dev)
        write_end = end_points is not None
        wp.launch(body_vertices_device, dim=self.body.n_v,
                  inputs=[x0, x1, wp.float64(fps), self.used_vertex, control.body_x, control.body_v,
                          end_points if write_end else control.body_x, int(write_end), self.pre], device=dev)
        wp.copy(self.pre_host[n % 2], self.pre)
        if self.pre_done[n % 2] is not None:
            wp.record_event(self.pre_done[n % 2])

    def take_body_frame(self, n: int):
        """(travel speed^2, v_body^2, faces used) of the last queue_body_frame(n), float64,
        read back in one small copy (waiting for it alone)."""
        if self.body.n_v == 0:
            return 0.0, 0.0, 0  # no body
        if self.pre_done[n % 2] is not None:
            wp.synchronize_event(self.pre_done[n % 2])
        p = self.pre_host[n % 2].numpy()
        return float(p[PRE_TRAVEL2]), float(p[PRE_VBODY2]), int(p[PRE_FACES])

    def select(self, samples, x: wp.array, x_lo: np.ndarray, x_hi: np.ndarray, pad: float, radius: float,
               use_near: bool, control):
        """Active samples of the frame into samples.active / samples.n_active (device only)."""
        dev, m = self.device, self.model
        s = samples.size
        self.n_active = samples.n_active  # zero here: the last queue_state_read reset it and counts
        occ_lo, inv_c, span = wp.vec3(0.0), 1.0, wp.vec3i(1, 1, 1)
        if use_near:
            occ_lo, inv_c, span, _ = self._occupancy(x, x_lo, x_hi, radius)
        else:
            if self.dil is None:
                self.dil = wp.zeros(1, dtype=int, device=dev)
        wp.launch(select_samples, dim=s,
                  inputs=[samples.sample_face, samples.sample_bary, m.body_faces, control.body_x, self.box, wp.float64(pad),
                          int(use_near), self.dil, occ_lo, inv_c, span, samples.active, samples.n_active, self.counts], device=dev)

    def _occupancy(self, x: wp.array, x_lo: np.ndarray, x_hi: np.ndarray, radius: float):
        """Occupancy grid (cube edge >= radius / OCC_CUBES_PER_RADIUS) of the garment's
        particles, dilated by OCC_CUBES_PER_RADIUS cubes: every point within L-inf `radius` of a
        vertex or element centroid lands in a marked cube (self.dil)."""
        dev, m = self.device, self.model
        c, span, reach = occupancy_cube(x_hi - x_lo, radius)
        cells = int(np.prod(span))
        lo = (x_lo - reach * c).astype(np.float32)
        if self.occ is None or self.occ.shape[0] < cells:
            cap = max(cells, 1024)
            self.occ = wp.zeros(cap, dtype=int, device=dev)
            self.dil = wp.zeros(cap, dtype=int, device=dev)
        occ, dil = self.occ[:cells], self.dil[:cells]
        occ.zero_()
        spv = wp.vec3i(int(span[0]), int(span[1]), int(span[2]))
        inv_c = float(np.float32(1.0 / c))
        n_anchor = m.n_instances * (m.n_verts + m.n_tris)
        wp.launch(mark_anchors, dim=n_anchor,
                  inputs=[x, m.faces, m.n_verts, max(m.n_tris, 1), m.n_instances * m.n_verts, wp.vec3(*lo), inv_c, spv, occ], device=dev)
        for axis, (src, dst) in enumerate(((occ, dil), (dil, occ), (occ, dil))):
            wp.launch(dilate_along_axis, dim=cells, inputs=[src, spv, axis, reach, dst], device=dev)
        return wp.vec3(*lo), inv_c, spv, cells

    # ------------------------------------------------------------------ after the substeps

    def read_state(self, x: wp.array, v: wp.array, fault: wp.array, pos_out: np.ndarray, vel_out: np.ndarray,
                   frame: int = 0):
        """queue_state_read, then take_state."""
        self.queue_state_read(x, v, fault, frame)
        return self.take_state(pos_out, vel_out, frame)

    def queue_state_read(self, x: wp.array, v: wp.array, fault: wp.array, frame: int):
        """Queue the one read-back of a step's result (the state at `frame`) behind the work
        issued so far: positions, velocities, the fault bits (reset) and the sample counts (see
        pack_state). Its host buffers are those of the frame's parity, so the read of the next
        frame may be queued before this one is taken."""
        dev, k = self.device, frame % 2
        wp.launch(pack_state, dim=1, inputs=[self.b, fault, self.n_active, self.counts, self.state_out], device=dev)
        wp.copy(self.state_host[k], self.state_out)
        if self.b * self.nv:
            wp.copy(self.x_host[k], x)
            wp.copy(self.v_host[k], v)
        if self.state_done[k] is not None:
            wp.record_event(self.state_done[k])

    def wait_state(self, frame: int):
        """Wait for the last queue_state_read(frame)'s copies (only for them: work queued after them runs on)."""
        if self.state_done[frame % 2] is not None:
            wp.synchronize_event(self.state_done[frame % 2])

    def take_state(self, pos_out: np.ndarray, vel_out: np.ndarray, frame: int):
        """The last queue_state_read(frame) (waiting for it): positions and velocities into pos_out /
        vel_out (B, V, 3), the fault bits and the sample counts."""
        self.wait_state(frame)
        b, k = self.b, frame % 2
        shape = (b, self.nv, 3)
        pos_out[...] = self.x_host[k].numpy().reshape(shape)
        vel_out[...] = self.v_host[k].numpy().reshape(shape)
        o = self.state_host[k].numpy().copy()
        return dict(faults=o[:b].astype(np.int64), n_active=int(o[b]), n_box=int(o[b + 1]))

    def launch_checks(self, x: wp.array, frame: int):
        """Start the success checks of garment state x at `frame` (the probe holds that frame's
        body in buffer frame % 2), reduced per instance and copied to the host without waiting:
        collect_checks(frame) reads them. The caller must not change x before they have run
        (stream order: launch them before the substeps that overwrite it). The buffers are
        those of frame % CHECK_SLOTS, so the checks of frames n + 1 and n + 2 may be launched
        before those of frame n are collected."""
        dev, k = self.device, frame % CHECK_SLOTS
        mesh = self.probe.mesh_id(frame) if self.do_depth else wp.uint64(0)
        if self.b * self.nv:
            wp.launch(vertex_checks, dim=self.b * self.nv,
                      inputs=[x, self.nv, self.attached, mesh, int(self.do_depth), 1.0e6, self.depth[k], self.depth_max, self.nonfinite],
                      device=dev)
        if self.n_judged:
            wp.launch(edge_checks, dim=self.b * self.n_judged,
                      inputs=[x, self.edges, self.rest, self.nv, self.n_judged, self.stretch_max], device=dev)
        wp.launch(pack_checks, dim=1, inputs=[self.b, self.stretch_max, self.depth_max, self.nonfinite, self.checks_out], device=dev)
        wp.copy(self.checks_host[k], self.checks_out)
        if self.checks_done[k] is not None:
            wp.record_event(self.checks_done[k])

    def collect_checks(self, frame: int):
        """The numbers of the last launch_checks of `frame`: stretch, depth, non-finite flag per instance."""
        k = frame % CHECK_SLOTS
        if self.checks_done[k] is not None:
            wp.synchronize_event(self.checks_done[k])
        o = self.checks_host[k].numpy().copy()
        b = self.b
        return dict(stretch=np.where(self.any_valid, o[:b], 1.0), depth=o[b:2 * b], nonfinite=o[2 * b:3 * b] != 0)

    def vertex_depths(self, frame: int) -> np.ndarray:
        """(B, V) depths of the last checks of `frame` (the non-finite fallback reads them)."""
        return self.depth[frame % CHECK_SLOTS].numpy()[: self.b * self.nv].reshape(self.b, self.nv).copy()
