"""simulate_garment: drive the cloth MPM with a per-frame body mesh sequence, frame by frame."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time

import numpy as np
import warp as wp

from . import collider as col
from .frame_device import FrameDevice
from .kernels import morton_codes
from .material import PartMaterials, as_material_list
from .model import Control, build_model, clone_state, initial_state
from .solver import FAULT_CFL, FAULT_NONFINITE, FAULT_OUTSIDE_GRID, MPMSolver, SolverConfig

STRETCH_LIMIT = 3.0  # DESIGN.md success definition: no edge beyond 3x its rest length
# check_every 0: times a frame whose garment reached the grid's edge is run again (each time
# on a grid padded for twice the spread the last attempt reached) before its result is kept with
# the warning
MAX_FRAME_RETRIES = 2
# SolverConfig.pipeline_frames: the frame ahead is set up for a top speed this much above the one
# the last frame started with (or the body's), so that a frame's result seldom exceeds it
AHEAD_SPEED_MARGIN = 1.25


@dataclasses.dataclass
class SimResult:
    positions: np.ndarray  # (B, N, V, 3) float32; frame 0 is the initial state
    velocities: np.ndarray  # (B, N, V, 3)
    ok: np.ndarray  # (B, N) bool, DESIGN.md success definition per frame
    reasons: list  # [B][N] str, "" where ok
    warnings: list  # [B][N] str: CFL clamp / left grid (not failures by definition)
    max_edge_stretch: np.ndarray  # (B, N)
    max_depth: np.ndarray  # (B, N) deepest non-attached vertex inside the body [m]
    substeps: np.ndarray  # (N-1,) substeps actually taken per frame
    timing: dict
    final_d3: np.ndarray | None = None  # (B, T, 3) element material normal directions at the end

    @property
    def success(self) -> np.ndarray:
        return self.ok.all(axis=1)

    def first_failure(self, b: int = 0):
        bad = np.nonzero(~self.ok[b])[0]
        return None if bad.size == 0 else (int(bad[0]), self.reasons[b][int(bad[0])])


def edge_stretch(x: np.ndarray, edges: np.ndarray, rest_len: np.ndarray) -> float:
    if edges.shape[0] == 0:
        return 1.0
    cur = np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)
    valid = rest_len > 1e-9
    if not valid.any():
        return 1.0
    return float(np.max(cur[valid] / rest_len[valid]))


def spread_speed(v: np.ndarray, near_body: bool) -> float:
    """Bound on how fast the garment's box can grow: relative vertex speed, or (when a body can
    stop part of it) the full speed. A uniformly translating garment is followed by re-centring."""
    if v.size == 0:
        return 0.0
    if near_body:
        return col.max_speed(v)
    rel = v - v.mean(axis=-2, keepdims=True)
    return col.max_speed(rel)


class BodyDepthProbe:
    """Per-frame check of how deep garment vertices sit inside the body (winding number).

    Two point buffers, each with its BVH, used by alternate frames (buffer k % 2 holds the body
    of frame k): a frame's set-up writes the body of the frame it steps into (k + 1) into one,
    while the checks of its start state (k), queued behind the last frame's substeps, read the
    other (FrameDevice.launch_checks)."""

    def __init__(self, body_faces: np.ndarray, n_body_verts: int, device: str):
        self.device = device
        self.enabled = body_faces.shape[0] > 0
        if self.enabled:
            self.buffers = [wp.zeros(n_body_verts, dtype=wp.vec3, device=device) for _ in range(2)]
            self.indices = wp.array(body_faces.reshape(-1).astype(np.int32), dtype=int, device=device)
            self.meshes = [None, None]

    def points(self, frame: int) -> wp.array:
        """The buffer that holds (or is to hold) the body of `frame`."""
        return self.buffers[frame % 2]

    def depths(self, body_x: np.ndarray, x: wp.array) -> np.ndarray:
        if not self.enabled:
            return np.zeros(len(x))
        self.points(0).assign(body_x.astype(np.float32))
        out = wp.zeros(len(x), dtype=float, device=self.device)
        wp.launch(col.penetration_depth, dim=len(x), inputs=[self.mesh_id(0), x, 1.0e6, out], device=self.device)
        return out.numpy()

    def mesh_id(self, frame: int):
        """The BVH over the points of `frame` (written on the device by the caller): built once a
        buffer, then refit."""
        k = frame % 2
        if self.meshes[k] is None:
            self.meshes[k] = wp.Mesh(points=self.buffers[k], indices=self.indices)
        else:
            self.meshes[k].refit()
        return self.meshes[k].id


# the steps of a frame's host part that simulate_garment times (timing["host_parts_s"]; the rest
# of host_s is the bookkeeping between them), and "queue_after", the host calls queued behind the
# substeps, which run while the device works and so count in substep_loop_s, not host_s
HOST_PARTS = ("fit_grid", "body_frame", "select", "queue_after", "read_state", "record")

# After the start-up push-out, edges stretched beyond this (a vertex pushed to another side of
# the body than its neighbours) are shortened back towards their rest length, a few rounds.
RELAX_STRETCH = 1.5
RELAX_ROUNDS = 20


def _shorten_stretched_edges(x, edges, rest, movable, limit):
    """One Jacobi round: every edge longer than limit x rest moves its movable ends towards rest
    length (half each); x (B, V, 3), rest (B, E). Returns the new x and the worst ratio before."""
    d = x[:, edges[:, 1]] - x[:, edges[:, 0]]
    length = np.linalg.norm(d, axis=-1)
    ratio = np.where(rest > 1e-9, length / np.maximum(rest, 1e-9), 1.0)
    worst = float(ratio.max()) if ratio.size else 1.0
    if worst <= limit:
        return x, worst
    over = ratio > limit
    corr = np.where(over[..., None], 0.5 * (1.0 - rest / np.maximum(length, 1e-12))[..., None] * d, 0.0)
    delta = np.zeros_like(x)
    count = np.zeros(x.shape[:2])
    for b in range(x.shape[0]):
        np.add.at(delta[b], edges[:, 0], corr[b])
        np.add.at(delta[b], edges[:, 1], -corr[b])
        np.add.at(count[b], edges[over[b], 0], 1.0)
        np.add.at(count[b], edges[over[b], 1], 1.0)
    step = delta / np.maximum(count, 1.0)[..., None]
    return x + step * movable[None, :, None], worst


def push_out(model, state, body_x: np.ndarray, offset: float, device: str, faces=None) -> int:
    """Move state vertices that lie inside the body (winding number) just outside it.
    faces: the closed body's faces (default: all of model.body_faces_np).

    A vertex goes to its closest surface point, which for a vertex deep in a crease can be far
    from where its neighbours go; edges that this stretches beyond RELAX_STRETCH x rest are then
    shortened (attached vertices fixed) and the result pushed out again, RELAX_ROUNDS times at
    most, so the start state is outside the body without torn edges where the geometry allows."""
    pts = wp.array(body_x.astype(np.float32), dtype=wp.vec3, device=device)
    faces = model.body_faces_np if faces is None else faces
    idx = wp.array(faces.reshape(-1).astype(np.int32), dtype=int, device=device)
    mesh = wp.Mesh(points=pts, indices=idx)
    shape = (model.n_instances, model.n_verts, 3)
    x_old = state.x.numpy().reshape(shape).copy()  # numpy() is a view on CPU
    attached = model.att_vertex_np

    def pushed(x):
        x_in = wp.array(x.reshape(-1, 3).astype(np.float32), dtype=wp.vec3, device=device)
        out = wp.clone(x_in)
        moved = wp.zeros(1, dtype=int, device=device)
        wp.launch(col.push_out_of_body, dim=len(x_in), inputs=[mesh.id, x_in, offset, out, moved], device=device)
        y = out.numpy().reshape(shape).copy()
        y[:, attached] = x_old[:, attached]  # attached vertices stay on the body
        return y, int(moved.numpy()[0])

    x, n_moved = pushed(x_old)
    if n_moved and model.edges_np.size:
        movable = np.ones(model.n_verts, dtype=bool)
        movable[attached] = False
        for _ in range(RELAX_ROUNDS):
            relaxed, worst = _shorten_stretched_edges(x.astype(np.float64), model.edges_np, model.rest_edge_len,
                                                      movable, RELAX_STRETCH)
            if worst <= RELAX_STRETCH:
                break
            x, _ = pushed(relaxed)
    state.x.assign(x.reshape(-1, 3).astype(np.float32))
    return int(np.any(x != x_old, axis=-1).sum())


def push_out_of_body(vertices, body_vertices, body_faces, offset: float, keep_ids=(), device: str = "cpu"):
    """(V,3) vertices with those inside the closed body mesh moved ``offset`` outside its surface.

    Tracked garments often dip into the body (a tracker's or another simulator's contact
    tolerance); the velocity projection can only stop further penetration, so the start state
    (and a rest shape taken from tracking) is resolved first. ``keep_ids`` (attached vertices)
    stay where they are. Returns (new vertices, number moved).
    """
    x = np.asarray(vertices, dtype=np.float32)
    pts = wp.array(np.asarray(body_vertices, dtype=np.float32), dtype=wp.vec3, device=device)
    idx = wp.array(np.asarray(body_faces, dtype=np.int32).reshape(-1), dtype=int, device=device)
    mesh = wp.Mesh(points=pts, indices=idx)
    x_in = wp.array(x, dtype=wp.vec3, device=device)
    out = wp.clone(x_in)
    moved = wp.zeros(1, dtype=int, device=device)
    wp.launch(col.push_out_of_body, dim=len(x), inputs=[mesh.id, x_in, float(offset), out, moved], device=device)
    pushed = out.numpy()
    changed = np.any(pushed != x, axis=-1)
    changed[np.asarray(keep_ids, dtype=np.int64)] = False
    result = np.array(vertices, dtype=np.float64)      # untouched vertices keep full precision
    result[changed] = pushed[changed]
    return result, int(changed.sum())


def lay_frame_samples(model, solver, control: Control, body_x0: np.ndarray, body_x1: np.ndarray, x_np: np.ndarray,
                      reach: float, travel: float, radius: float, cfg: SolverConfig) -> int:
    """Host path of a frame's collider samples (merge off, or a body too fine to lay once): the
    faces that can reach the grid box (+ reach) between body_x0 and body_x1, their samples near
    the box (+ travel), those within `radius` of a garment particle (cull_samples), merged
    (merge_samples), into control. Returns the count laid before the cull."""
    device, dx = solver.device, solver.dx
    glo, ghi = solver.grid_box()
    box_lo, box_hi = glo.min(axis=0) - reach, ghi.max(axis=0) + reach
    fids = col.cull_faces(body_x0, body_x1, model.body_faces_np, box_lo, box_hi)
    anchors = x_np.reshape(-1, 3)
    if model.n_tris:
        anchors = np.concatenate([anchors, x_np[:, model.faces_np].mean(axis=2).reshape(-1, 3)])
    sf, sb = col.face_samples(body_x0, model.body_faces_np, fids, dx, cfg.collider_sample_spacing, lo=box_lo - travel,
                              hi=box_hi + travel)
    laid = int(sf.size)
    if cfg.cull_samples and sf.size:
        pts = np.einsum("si,sij->sj", sb, body_x0[model.body_faces_np[sf]])
        keep = col.near_points_mask(pts, anchors, radius)
        sf, sb = sf[keep], sb[keep]
    if cfg.merge_samples:
        sf, sb, gstart, gfaces = col.merge_samples(model.body_faces_np, sf, sb)
        control.group_start = wp.array(gstart, dtype=int, device=device)
        control.group_faces = wp.array(gfaces, dtype=int, device=device)
        control.active = wp.array(np.arange(sf.size, dtype=np.int32), dtype=int, device=device)
        control.n_active = wp.array(np.array([sf.size], dtype=np.int32), dtype=int, device=device)
    control.sample_face = wp.array(sf, dtype=int, device=device)
    control.sample_bary = wp.array(sb, dtype=wp.vec3, device=device)
    control.n_samples = int(sf.size)
    return laid


def _inverse(order: np.ndarray) -> np.ndarray:
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    return inv


def morton_renumbering(rest_vertices: np.ndarray, faces: np.ndarray, cell: float):
    """(vertex_order, face_order, new_of_old, renumbered faces): the garment's vertices sorted by
    the Morton code of their rest-pose cell, its triangles by their centroid's. New vertex i is
    old vertex vertex_order[i], new triangle t is old face_order[t]; new_of_old maps old vertex
    ids to new ones."""
    rest = np.asarray(rest_vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    vertex_order = np.argsort(morton_codes(rest, cell), kind="stable")
    new_of_old = _inverse(vertex_order)
    face_order = np.argsort(morton_codes(rest[faces].mean(axis=1), cell), kind="stable")
    return vertex_order, face_order, new_of_old, new_of_old[faces[face_order]].astype(np.int32)


def _renumberable(rest_vertices, faces, attachment) -> bool:
    """Vertex ids in range, so that the renumbering can map them; otherwise the plain path runs
    and build_model names the problem."""
    n_v = len(rest_vertices)
    ids = [np.asarray(faces).reshape(-1)] + ([] if attachment is None else [np.asarray(attachment[0]).reshape(-1)])
    return ids[0].size > 0 and all(a.size == 0 or (0 <= a.min() and a.max() < n_v) for a in ids)


def _simulate_renumbered(rest_vertices, faces, attachment, materials, initial_vertices, initial_velocities, cfg, rest_args):
    """simulate_garment on the Morton-renumbered garment (SolverConfig.morton_particles), the
    result put back in the caller's vertex and triangle order."""
    rest = np.asarray(rest_vertices, dtype=np.float64)
    vertex_order, face_order, new_of_old, new_faces = morton_renumbering(rest, faces, rest_args["dx"])
    if attachment is not None:
        attachment = (new_of_old[np.asarray(attachment[0], dtype=np.int64).reshape(-1)], *attachment[1:])
    mats = [PartMaterials(m.materials, m.tri_part[face_order]) if isinstance(m, PartMaterials) and m.tri_part.size == len(face_order)
            else m for m in as_material_list(materials)]

    def per_vertex(a):  # (V, 3) or (B, V, 3); a broadcast (3,) velocity is the same for every vertex
        return a if a is None or np.ndim(a) < 2 else np.asarray(a)[..., vertex_order, :]

    r = simulate_garment(rest[vertex_order], new_faces, attachment, materials=mats, initial_vertices=per_vertex(initial_vertices),
                         initial_velocities=per_vertex(initial_velocities), config=dataclasses.replace(cfg, morton_particles=False),
                         **rest_args)
    return dataclasses.replace(r, positions=r.positions[:, :, new_of_old], velocities=r.velocities[:, :, new_of_old],
                               final_d3=None if r.final_d3 is None else r.final_d3[:, _inverse(face_order)])


def simulate_garment(
    rest_vertices,
    faces,
    attachment,
    body_faces,
    body_frames,
    fps: float,
    materials,
    dx: float,
    substeps: int = 400,
    device: str = "cpu",
    initial_vertices=None,
    initial_velocities=None,
    progress=None,
    config: SolverConfig | None = None,
    check_depth: bool = True,
    resolve_initial_penetration: bool = False,
    closed_body_faces: int | None = None,
) -> SimResult:
    """Simulate B = len(materials) instances of one garment over N body frames, one launch per kernel.

    rest_vertices (V,3): rest shape before rest_shape_alpha; initial_vertices (V,3) or (B,V,3):
    the start positions (default: rest_vertices, unscaled). attachment: (vertex_ids, body_tri_ids,
    barycentrics) or None. body_faces (Fb,3), body_frames (N,Vb,3) [m]. substeps: requested per
    frame; raised per frame to satisfy the CFL and elastic bounds. progress(frame, n_frames).
    resolve_initial_penetration: before simulating, move start vertices found inside the body
    (frame 0) to the closest surface point + dx/2; the count is in timing["pushed_out_vertices"].
    closed_body_faces: only the first this many body faces (the closed body) are used by the
    depth probe and the start-up push-out (winding numbers need a closed mesh); the faces after
    them (scene colliders appended by scene.append_colliders: a floor, a chair) only collide.
    None = all faces.
    """
    cfg = (config or SolverConfig()).resolved(wp.get_device(device).is_cuda)
    if cfg.morton_particles and _renumberable(rest_vertices, faces, attachment):
        return _simulate_renumbered(rest_vertices, faces, attachment, materials, initial_vertices, initial_velocities, cfg,
                                    dict(body_faces=body_faces, body_frames=body_frames, fps=fps, dx=dx, substeps=substeps,
                                         device=device, progress=progress, check_depth=check_depth,
                                         resolve_initial_penetration=resolve_initial_penetration,
                                         closed_body_faces=closed_body_faces))
    t_start = time.perf_counter()
    frames = np.asarray(body_frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[2] != 3 or frames.shape[0] < 1:
        raise ValueError("body_frames must be (N, Vb, 3)")
    if not np.all(np.isfinite(frames)):
        raise ValueError("body_frames contain non-finite values")
    if not (fps > 0 and substeps >= 1):
        raise ValueError("fps must be > 0 and substeps >= 1")
    rest = np.asarray(rest_vertices, dtype=np.float64)
    model = build_model(rest, faces, materials, attachment, body_faces, device=device)
    solver = MPMSolver(model, dx, cfg)
    x0 = rest if initial_vertices is None else initial_vertices
    s0 = initial_state(model, x0, initial_velocities)
    pushed = 0
    closed_faces = model.body_faces_np if closed_body_faces is None else model.body_faces_np[:int(closed_body_faces)]
    if resolve_initial_penetration and closed_faces.shape[0]:
        pushed = push_out(model, s0, frames[0], 0.5 * dx, device, closed_faces)
        s0 = initial_state(model, s0.x.numpy().reshape(model.n_instances, model.n_verts, 3), initial_velocities)
    s1 = clone_state(s0)
    control = Control(
        body_x=wp.array(frames[0].astype(np.float32), dtype=wp.vec3, device=device),
        body_v=wp.zeros(frames.shape[1], dtype=wp.vec3, device=device),
        sample_face=wp.zeros(0, dtype=int, device=device),
        sample_bary=wp.zeros(0, dtype=wp.vec3, device=device),
    )
    # the run's collider samples, laid and merged once (per frame: only the selection near the garment)
    samples = None
    spacing = cfg.collider_sample_spacing
    if cfg.merge_samples and col.BodySamples.fits(model.body_faces_np, frames, dx, spacing):
        samples = col.BodySamples(model.body_faces_np, frames, dx, device, spacing)
        control.sample_face, control.sample_bary = samples.sample_face, samples.sample_bary
        control.group_start, control.group_faces = samples.group_start, samples.group_faces
        control.active, control.n_active, control.sample_capacity = samples.active, samples.n_active, samples.size
    probe = BodyDepthProbe(closed_faces, frames.shape[1], device) if check_depth else BodyDepthProbe(np.zeros((0, 3), np.int32), 0, device)
    attached = np.zeros(model.n_verts, dtype=bool)
    attached[model.att_vertex_np] = True

    n_frames, b, n_v = frames.shape[0], model.n_instances, model.n_verts
    pos = np.zeros((b, n_frames, n_v, 3), dtype=np.float32)
    vel = np.zeros_like(pos)
    ok = np.ones((b, n_frames), dtype=bool)
    reasons = [[""] * n_frames for _ in range(b)]
    warns = [[""] * n_frames for _ in range(b)]
    stretch = np.ones((b, n_frames))
    depth = np.zeros((b, n_frames))
    n_sub = np.zeros(max(n_frames - 1, 0), dtype=np.int64)
    frame_s = np.zeros(max(n_frames - 1, 0))
    frame_cpu_s = np.zeros(max(n_frames - 1, 0))
    substep_s = np.zeros(max(n_frames - 1, 0))
    substep_cpu_s = np.zeros(max(n_frames - 1, 0))
    faces_used = np.zeros(max(n_frames - 1, 0), dtype=np.int64)
    n_samples_raw = np.zeros(max(n_frames - 1, 0), dtype=np.int64)
    n_samples_used = np.zeros(max(n_frames - 1, 0), dtype=np.int64)
    frame_dt = 1.0 / fps
    g = float(np.linalg.norm(model.gravity))

    # Edges with both ends attached are stretched by the body, not the solver: not judged.
    free_edge = ~(attached[model.edges_np[:, 0]] & attached[model.edges_np[:, 1]]) if model.edges_np.size else \
        np.zeros(0, dtype=bool)
    judged_edges = model.edges_np[free_edge]

    judged_rest = (np.stack([model.rest_edge_len[i][free_edge] for i in range(b)]) if judged_edges.shape[0]
                   else np.zeros((b, 0)))
    fd = FrameDevice(model, frames, device, probe, check_depth, attached, judged_edges, judged_rest)
    cuda = fd.cuda
    host_s = np.zeros(max(n_frames - 1, 0))
    # the host part of each frame by step (seconds; where host_s goes: timing["host_parts_s"])
    host_parts = {name: np.zeros(max(n_frames - 1, 0)) for name in HOST_PARTS}

    @contextlib.contextmanager
    def host_part(name, n):
        t = time.perf_counter()
        yield
        host_parts[name][n] += time.perf_counter() - t

    def record(n, st, x_np):
        """Success checks of frame n from the device-reduced numbers (st: FrameDevice.collect_checks)."""
        d_all = None
        for i in range(b):
            why = []
            if st["nonfinite"][i]:
                # failure path: the former host checks, so NaN/inf propagate into the numbers as before
                why.append("non-finite positions")
                stretch[i, n] = edge_stretch(x_np[i], judged_edges, model.rest_edge_len[i][free_edge])
                if d_all is None:
                    d_all = fd.vertex_depths(n) if fd.do_depth else np.zeros((b, n_v))
                depth[i, n] = float(d_all[i].max()) if n_v else 0.0
            else:
                stretch[i, n] = float(st["stretch"][i])
                depth[i, n] = float(st["depth"][i]) if (check_depth and n_v) else 0.0
            if stretch[i, n] > STRETCH_LIMIT:
                why.append(f"edge stretch {stretch[i, n]:.2f}x > {STRETCH_LIMIT:.0f}x rest")
            if depth[i, n] > dx:
                why.append(f"vertex {depth[i, n] * 100:.1f} cm inside the body (> dx = {dx * 100:.1f} cm)")
            if why:
                ok[i, n] = False
                reasons[i][n] = f"frame {n}: " + "; ".join(why)

    # The checks of a frame's result are queued right after the read-back of that result, behind
    # the substeps: the device runs them while the host takes the state and sets up the next
    # frame, and the host collects them after the next frame's read-back.
    step_faults = {}  # frame -> the fault bits of the step into it, applied once its checks are recorded

    def finish_checks(n):
        record(n, fd.collect_checks(n), pos[:, n])
        f = step_faults.pop(n, None)
        for i in range(b if f is not None else 0):
            if int(f[i]) & FAULT_NONFINITE:
                ok[i, n] = False
                reasons[i][n] = (reasons[i][n] or f"frame {n}: ") + "; non-finite step result (last finite state kept)"

    if fd.do_depth:
        probe.points(0).assign(frames[0].astype(np.float32))
    fd.read_state(s0.x, s0.v, solver.fault, pos[:, 0], vel[:, 0])
    fd.launch_checks(s0.x, 0)
    x_np, v_np = np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(vel[:, 0])
    # check_every 0: no host check inside a frame. The grid is sized at the frame's start for
    # the frame's growth; should the garment still reach the grid's edge (G2P's outside-grid
    # fault: a stencil lost nodes), the frame is run again from its start on a grown grid.
    in_frame_checks = bool(cfg.check_every)
    # a fixed grid (dense_box) cannot grow: there a re-run would repeat the same frame
    rerun_on_edge = not in_frame_checks and cfg.dense_box is None
    # each frame's start state, for its re-runs, by frame % 3: the next frame's start is copied
    # behind the substeps of this one before the host knows whether this one is kept, and the
    # pipelined loop has queued the frame after that too
    frame_starts = [clone_state(s0) for _ in range(3)] if rerun_on_edge else None
    frame_retries = np.zeros(max(n_frames - 1, 0), dtype=np.int64)
    near_body = model.n_body_faces > 0
    pipelined = bool(cfg.pipeline_frames) and rerun_on_edge and samples is not None
    frames_ahead, ahead_misses = 0, 0
    # the body's top speed per frame over all its vertices (float64, the sums of the device's
    # body_vertices_device, so the same travel): bounds the culled faces' speed (v_body)
    body_speed = np.zeros(max(n_frames - 1, 0))
    if frames.shape[1] and n_frames > 1:
        d = (frames[1:] - frames[:-1]) * float(fps)
        body_speed = np.sqrt(((d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]) + d[..., 2] * d[..., 2]).max(axis=1))

    def steps_for(v_top: float) -> int:
        return max(int(substeps), int(math.ceil(frame_dt / solver.max_dt(v_top) - 1e-9)))

    def set_up(n, x_s, v_s, extra_growth=0.0, grow=False, bound=None, timed_in=None):
        """Frame n's set-up (grid fit, body inputs, sample selection, queued on the device) and
        its substep count, from its start state (x_s, v_s) or, with `bound` (ahead_bound), from
        bounds on that state while the frame before still runs. With a bound it returns None,
        queuing nothing, where the bound could decide a grid growth or the substep count.
        timed_in: as run_frame's."""
        timed_in = n if timed_in is None else timed_in
        if bound is None:
            v_top, v_spread = col.max_speed(v_s), spread_speed(v_s, True)
            boxes = x_s
        else:  # spread_speed(v, True) is max_speed(v)
            v_top = v_spread = bound["speed"]
            boxes = bound["corners"]
        v_garment = v_top + g * frame_dt
        dt_est = min(frame_dt / substeps, solver.max_dt(v_garment))
        if in_frame_checks:
            expected_growth = spread_speed(v_s, near_body) * min(frame_dt, cfg.check_every * dt_est)
        else:  # the whole frame, gravity's share included (the in-frame checks add it as they go)
            # near_body=True even without a body (the full speed, not the relative one): the box
            # must hold the frame's translation too, as the re-centring comes only every
            # recenter_every substeps (CUDA 40)
            expected_growth = v_spread * frame_dt + 0.5 * g * frame_dt ** 2 + extra_growth
        if bound is not None:
            # the culled faces' top speed is at most the whole body's; the substep count only
            # grows with the speed, so where the bound gives the count of no speed at all (the
            # request or the elastic bound), the exact speeds give it too. The grid: a frame is
            # set up ahead only where the last one's start would not grow it (bound_holds checks
            # that its result does not either: the same decision as the plain loop's).
            if steps_for(max(v_garment, body_speed[n])) != steps_for(0.0) or \
                    not solver.fits(bound["start"][:, 0], bound["start"][:, 1], expected_growth):
                return None
        reallocations = solver.grid_reallocations
        with host_part("fit_grid", timed_in):
            solver.fit_grid(s0, expected_growth=expected_growth, host_x=boxes if bound is None else bound["start"])
        if grow and solver.grid_reallocations == reallocations:
            solver.grow_grid(s0)  # the padding already held that much: the edge came from elsewhere
        # Body faces that can reach any instance's grid during this frame (device: the grid box
        # from the origins, the face cull, the body's collider inputs and top speeds).
        reach = v_garment * frame_dt + 2.0 * dx
        top = (np.asarray(solver.dims) - 1) * solver.dx
        with host_part("body_frame", timed_in):
            fd.queue_body_frame(n, solver.origin, top, reach, fps, control, probe.points(n + 1) if fd.do_depth else None)
            if bound is None:
                travel2, v_body2, faces_used[n] = fd.take_body_frame(n)
                travel_speed, v_body = math.sqrt(travel2), math.sqrt(v_body2)
            else:  # taken with the frame's result (ahead frames)
                travel_speed = v_body = body_speed[n]
        # samples are laid at the frame's start: keep those the body can carry into the box
        travel = travel_speed * frame_dt
        # A sample splats to nodes within 1.5 dx of it; a garment particle (vertex or element
        # centroid) reads nodes within 1.5 dx. Over the frame the body moves <= travel, the
        # garment <= max(its speed, the body's) * frame_dt; +1 dx slack. Farther samples cannot
        # touch a node that carries garment mass during this frame (and so looser bounds only
        # select samples that splat nothing: the ahead frames' results are the exact ones).
        radius = 4.0 * dx + travel + max(v_garment, v_body) * frame_dt
        if samples is not None:
            # the run's merged sample set (laid once): this frame's active samples, selected and
            # compacted on the device (frame_device.FrameDevice.select)
            xs = boxes.reshape(-1, 3)
            with host_part("select", timed_in):
                x_lo, x_hi = col.point_bounds(xs) if xs.size else (np.zeros(3), np.zeros(3))
                fd.select(samples, s0.x, x_lo, x_hi, travel, radius, bool(cfg.cull_samples and xs.size), control)
            # CUDA: the splat is launched over the whole set (count on the device, read with the
            # frame's results); CPU: over the active ones (a read here costs nothing)
            control.n_samples = samples.size if cuda else int(samples.n_active.numpy()[0])
        else:
            n_samples_raw[n] = lay_frame_samples(model, solver, control, frames[n], frames[n + 1], x_s, reach, travel,
                                                 radius, cfg)
            n_samples_used[n] = control.n_samples
        return steps_for(max(v_garment, v_body))

    def run_frame(n, steps, timed_in=None):
        """Queue frame n's substeps, then behind them the read-back of its result (garment state,
        faults, sample counts), its checks (collected a frame later) and its copy as the next
        frame's start: the device runs them while the host goes on. The host's time goes to the
        frame `timed_in` (default n: a frame queued ahead is timed in the one it was queued in)."""
        nonlocal s0, s1
        timed_in = n if timed_in is None else timed_in
        n_sub[n] = steps
        dt = frame_dt / steps
        # Substeps run in device-only chunks (one re-centring period; a CUDA graph on GPU); the
        # only host reads inside a frame are the grid-size checks every check_every substeps
        # (none with check_every 0).
        chunk = solver.chunk_substeps()
        ts, tsc = time.perf_counter(), time.thread_time()
        i = 0
        while i < steps:
            if in_frame_checks and i and i % cfg.check_every == 0:
                # host check of the grid size: the garment may spread, not only translate
                v_now = spread_speed(s0.v.numpy().reshape(b, n_v, 3), near_body) + g * cfg.check_every * dt
                solver.fit_grid(s0, expected_growth=v_now * cfg.check_every * dt)
            k = min(chunk, steps - i, cfg.check_every - i % cfg.check_every if in_frame_checks else chunk)
            solver.run_substeps(s0, s1, control, dt, k)
            if k % 2:
                s0, s1 = s1, s0
            i += k
        with host_part("queue_after", timed_in):
            fd.queue_state_read(s0.x, s0.v, solver.fault, n + 1)
            fd.launch_checks(s0.x, n + 1)
            if frame_starts is not None:
                frame_starts[(n + 1) % 3].assign(s0)
        substep_s[timed_in] += time.perf_counter() - ts
        substep_cpu_s[timed_in] += time.thread_time() - tsc

    def take_frame(n):
        """Wait for frame n's result and take it into pos / vel (n + 1); its fault bits and counts."""
        ts, tsc = time.perf_counter(), time.thread_time()
        fd.wait_state(n + 1)
        substep_s[n] += time.perf_counter() - ts  # the substep loop to its read-back, every attempt
        substep_cpu_s[n] += time.thread_time() - tsc
        with host_part("read_state", n):
            return fd.take_state(pos[:, n + 1], vel[:, n + 1], n + 1)

    def ahead_bound(n, x_s, v_s):
        """Bounds on frame n's result from its start: the top speed over the frame (the start's,
        gravity's share added, or the body's, which can carry the garment along, with a quarter
        more), each instance's box grown by that speed over the frame plus a cell (corners
        (B, 2, 3)) and the start's boxes. Checked against the result (bound_holds) before the
        frame after, set up from them, is kept."""
        speed = AHEAD_SPEED_MARGIN * max(col.max_speed(v_s) + g * frame_dt, body_speed[n])
        lo, hi = col.point_bounds(x_s)
        w = speed * frame_dt + dx
        return dict(speed=speed, corners=np.stack([lo - w, hi + w], axis=1), start=np.stack([lo, hi], axis=1))

    def bound_holds(bound, x_e, v_e) -> bool:
        """The result x_e, v_e is within the bound, and the plain loop would not grow the grid
        for the next frame either (fit_grid's test, first attempt)."""
        lo, hi = col.point_bounds(x_e)
        growth = spread_speed(v_e, True) * frame_dt + 0.5 * g * frame_dt ** 2
        return bool(col.max_speed(v_e) <= bound["speed"] and np.all(lo >= bound["corners"][:, 0])
                    and np.all(hi <= bound["corners"][:, 1]) and solver.fits(lo, hi, growth))

    queued = False  # frame n's set-up and substeps were queued by the frame before (pipelined)
    for n in range(n_frames - 1):
        t0 = time.perf_counter()
        c0 = time.thread_time()
        x_start, v_start = x_np, v_np
        if not queued:
            run_frame(n, set_up(n, x_start, v_start))
        # pipelined: frame n + 1 goes on the device behind frame n, set up from bounds on its result
        ahead = None
        if pipelined and n + 2 < n_frames:
            bound = ahead_bound(n, x_start, v_start)
            steps_ahead = set_up(n + 1, None, None, bound=bound, timed_in=n)
            if steps_ahead is not None:
                run_frame(n + 1, steps_ahead, timed_in=n)
                ahead = bound
        st = take_frame(n)
        if queued:
            faces_used[n] = fd.take_body_frame(n)[2]
        extra_growth = 0.0
        while rerun_on_edge and frame_retries[n] < MAX_FRAME_RETRIES and np.any(st["faults"] & FAULT_OUTSIDE_GRID):
            # the last attempt lost stencil nodes at the grid's edge: again from the start, on
            # a grid padded for twice the spread that attempt reached (its edge slowed it)
            frame_retries[n] += 1
            if ahead is not None:  # the frame ahead ran on from that attempt's end: back to it
                s0.assign(frame_starts[(n + 1) % 3])
                ahead = None
                ahead_misses += 1
            lo1, hi1 = solver.garment_bounds(s0)
            s0.assign(frame_starts[n % 3])
            solver.restart_from(s0)
            lo0, hi0 = solver.garment_bounds(s0)
            extra_growth = 2.0 * max(extra_growth, float(((hi1 - lo1) - (hi0 - lo0)).max()), dx)
            run_frame(n, set_up(n, x_start, v_start, extra_growth, grow=True))
            st = take_frame(n)
        x_np, v_np = np.ascontiguousarray(pos[:, n + 1]), np.ascontiguousarray(vel[:, n + 1])
        if ahead is not None:
            if bound_holds(ahead, x_np, v_np):
                frames_ahead += 1
            else:  # the frame ahead was set up on a bound that failed: again from its start
                ahead_misses += 1
                ahead = None
                # its substeps may still run: the exact set-up may grow the grid, which frees
                # the arrays and graphs they use (the re-run above waits in garment_bounds)
                wp.synchronize_device(device)
                s0.assign(frame_starts[(n + 1) % 3])
                solver.restart_from(s0)
                n_sub[n + 1] = 0
        faults = st["faults"]
        if samples is not None:
            n_samples_raw[n] = st["n_box"]
            n_samples_used[n] = st["n_active"]
        with host_part("record", n):
            finish_checks(n)
        step_faults[n + 1] = faults
        frame_s[n] = time.perf_counter() - t0  # the whole frame, checks included
        frame_cpu_s[n] = time.thread_time() - c0  # CPU time of this thread (Warp's CPU kernels run on it)
        host_s[n] = frame_s[n] - substep_s[n]
        for i in range(b):
            f = int(faults[i])
            w = []
            if f & FAULT_CFL:
                w.append("speed clamped to dx/dt")
            if f & FAULT_OUTSIDE_GRID:
                w.append("vertex near grid border")
            warns[i][n + 1] = "; ".join(w)
        if progress is not None:
            progress(n + 1, n_frames)
        queued = ahead is not None
    finish_checks(n_frames - 1)
    timing = {
        "total_s": time.perf_counter() - t_start,
        "frame_s": frame_s.tolist(),
        "frame_cpu_s": frame_cpu_s.tolist(),
        "host_s": host_s.tolist(),  # frame_s - substep_loop_s: per-frame work outside the substeps
        "substep_loop_s": substep_s.tolist(),
        "substep_loop_cpu_s": substep_cpu_s.tolist(),
        "grid_dims": list(solver.dims),
        "grid_nodes_per_instance": solver.n_nodes,
        "grid_bytes": solver.grid_bytes(),
        "particle_bytes": solver.particle_bytes(),
        "grid_reallocations": solver.grid_reallocations,
        "body_faces_total": int(model.n_body_faces),
        "body_faces_used": faces_used.tolist(),
        "collider_samples_laid": n_samples_raw.tolist(),
        "collider_samples_splatted": n_samples_used.tolist(),
        "elastic_dt": solver.elastic_dt(),
        "instances": b,
        "pushed_out_vertices": pushed,
        "device": str(device),
        "graph_captures": solver.graph_captures,
        "graph_launches": solver.graph_launches,
        "graph_chained_edges": solver.chained_edges,  # programmatic edges (SolverConfig.chain_launches)
        "collider_samples_laid_total": int(n_samples_raw.sum()),
        "frame_retries": frame_retries.tolist(),  # frames run again on a grown grid (check_every 0)
        "frames_ahead": frames_ahead,  # frames set up from bounds and kept (pipeline_frames)
        "ahead_misses": ahead_misses,  # frames set up from bounds that failed, run again
        "host_parts_s": {name: t.tolist() for name, t in host_parts.items()},
    }
    d3 = s0.d3.numpy().reshape(b, model.n_tris, 3)
    return SimResult(pos, vel, ok, reasons, warns, stretch, depth, n_sub, timing, d3)
