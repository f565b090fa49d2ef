"""Ground-truth garment dynamics for the synthetic capture, from Newton's VBD cloth solver.

The tracked garment meshes of a generated capture must come from a simulator that is *not*
the project's own MPM solver, or fitting measures nothing. This module drives
``newton.solvers.SolverVBD`` (Vertex Block Descent, on NVIDIA Warp):

* the garment is a VBD cloth (neo-Hookean membrane + dihedral bending, per-area density);
* the body is a second triangle mesh in the same Newton model whose particles are
  *kinematic* (``ParticleFlags.ACTIVE`` cleared): their positions are written before every
  substep, linearly interpolated between the two captured frames around it. VBD's
  vertex-triangle / edge-edge contact (``particle_enable_self_contact``) then makes the body
  a moving collision mesh for the garment, with friction;
* the attachment band vertices are kinematic too: each rides on its body triangle, at its
  barycentric point plus the rest offset it had from that point at frame 0, expressed in the
  triangle's local frame (so a band that sits on the body follows it exactly and a band that
  sits a few millimetres off keeps that gap).

Units: metres, seconds, kilograms; gravity -9.81 m/s^2 along -Y (Newton's up axis set to Y).

Only numpy arrays go in and out; ``newton`` / ``warp`` are imported lazily so importing this
module never needs the optional ``[synth]`` extra.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Callable

import numpy as np
import warp as wp

GRAVITY = 9.81
_BODY_REF_SCALE = 2.0e-4  # body size in the contact-filter reference (see simulate_ground_truth)
_EXCLUSION_RADIUS = 1.0e-3  # [m] pairs closer than this in that reference are not contacts

#: Default cloth material (VBD's parameterisation, SI units). Roughly a light cotton skirt.
DEFAULT_MATERIAL: dict[str, float] = {
    # per-area density of the cloth [kg/m^2]
    "density": 0.2,
    # membrane (neo-Hookean) stiffness: tri_ke (shear-like, mu*h) and tri_ka (area, lambda*h) [N/m]
    "stretch_stiffness": 2.0e3,
    "area_stiffness": 2.0e3,
    # dihedral-angle bending stiffness edge_ke [N*m/rad]
    "bend_stiffness": 5.0e-5,
    # Rayleigh-style damping coefficients of the membrane (tri_kd) and bending (edge_kd) terms [s]
    "stretch_damping": 1.0e-4,
    "bend_damping": 1.0e-5,
    # contact (body and self) with VBD's log-barrier/penalty stiffness [N/m], damping, Coulomb friction
    "contact_stiffness": 1.0e3,
    "contact_damping": 1.0e-3,
    "friction": 0.5,
    # contact interaction distance (cloth thickness seen by contacts) and extra detection slack [m]
    "contact_margin": 4.0e-3,
    "contact_gap": 3.0e-3,
}


@dataclasses.dataclass
class GroundTruthResult:
    """What :func:`simulate_ground_truth` returns.

    ``positions`` is the (N, V, 3) float32 garment sequence (frame k at time k / fps).
    ``material`` is the fully resolved material (defaults filled in) and ``solver`` the solver
    settings; both are meant for the generator's *private* ground-truth file, never for the
    fitting stages. ``np.asarray(result)`` gives ``positions``.
    """

    positions: np.ndarray
    material: dict[str, float]
    solver: dict[str, Any]
    timings: dict[str, float]

    def __array__(self, dtype=None, copy=None):
        return self.positions if dtype is None else self.positions.astype(dtype)

    @property
    def shape(self):
        return self.positions.shape

    def record(self) -> dict[str, Any]:
        """JSON-serialisable provenance: simulator, version, material, solver settings."""
        return {
            "simulator": "newton.solvers.SolverVBD",
            "material": dict(self.material),
            "solver": dict(self.solver),
        }


class GroundTruthError(RuntimeError):
    """The simulation could not produce a valid sequence (bad input or non-finite state)."""


def resolve_material(material: dict | None) -> dict[str, float]:
    """Defaults filled in; unknown keys are an error (a typo must not silently use a default)."""
    out = dict(DEFAULT_MATERIAL)
    for k, v in (material or {}).items():
        if k not in DEFAULT_MATERIAL:
            raise ValueError(f"unknown garment material key {k!r}; known: {sorted(DEFAULT_MATERIAL)}")
        v = float(v)
        if not np.isfinite(v) or v < 0:
            raise ValueError(f"material {k!r} must be finite and >= 0, got {v}")
        out[k] = v
    if out["density"] <= 0:
        raise ValueError("material 'density' must be > 0")
    return out


# ----------------------------------------------------------------------------------------------
# geometry helpers (numpy)


def _tri_frames(verts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """Orthonormal frame (rows e1, e2, n) of each triangle, (A, 3, 3)."""
    a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    e1 = b - a
    n = np.cross(e1, c - a)
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-20)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    e2 = np.cross(n, e1)
    return np.stack([e1, e2, n], axis=1)


def _bary_points(verts: np.ndarray, tris: np.ndarray, bary: np.ndarray) -> np.ndarray:
    return np.einsum("ak,akd->ad", bary, verts[tris])


class _Attachment:
    """Prescribed positions of the attachment band: bary point + rest offset in the tri frame."""

    def __init__(self, body0, body_faces, garment0, ids, tri, bary):
        self.tris = body_faces[tri]
        self.bary = bary
        p0 = _bary_points(body0, self.tris, bary)
        fr0 = _tri_frames(body0, self.tris)
        # local offset coordinates (e1, e2, n)
        self.local = np.einsum("aij,aj->ai", fr0, garment0[ids] - p0)

    def positions(self, body: np.ndarray) -> np.ndarray:
        p = _bary_points(body, self.tris, self.bary)
        fr = _tri_frames(body, self.tris)
        return p + np.einsum("aij,ai->aj", fr, self.local)


def _check_inputs(body_frames, body_faces, garment_rest, garment_faces, ids, tri, bary, fps, substeps):
    def finite(name, a):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or inf")

    if body_frames.ndim != 3 or body_frames.shape[2] != 3 or body_frames.shape[0] < 1:
        raise ValueError(f"body_frames must be (N, Vb, 3), got {body_frames.shape}")
    if garment_rest.ndim != 2 or garment_rest.shape[1] != 3:
        raise ValueError(f"garment_rest must be (V, 3), got {garment_rest.shape}")
    for name, f, nv in (("body_faces", body_faces, body_frames.shape[1]),
                        ("garment_faces", garment_faces, garment_rest.shape[0])):
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"{name} must be (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= nv):
            raise ValueError(f"{name} index out of range [0, {nv})")
    finite("body_frames", body_frames)
    finite("garment_rest", garment_rest)
    if not (len(ids) == len(tri) == len(bary)):
        raise ValueError("attach_vertex_ids, attach_body_tri and attach_bary must have the same length")
    if len(ids):
        if ids.min() < 0 or ids.max() >= garment_rest.shape[0]:
            raise ValueError("attach_vertex_ids out of range of the garment vertices")
        if len(np.unique(ids)) != len(ids):
            raise ValueError("attach_vertex_ids has duplicates")
        if tri.min() < 0 or tri.max() >= body_faces.shape[0]:
            raise ValueError("attach_body_tri out of range of the body faces")
        if bary.shape[1:] != (3,):
            raise ValueError(f"attach_bary must be (A, 3), got {bary.shape}")
        finite("attach_bary", bary)
    if not (fps > 0) or substeps < 1:
        raise ValueError("fps must be > 0 and substeps >= 1")


@wp.kernel
def _scatter_kinematic(
    idx: wp.array(dtype=wp.int32),
    pos: wp.array2d(dtype=wp.vec3),
    row: int,
    q0: wp.array(dtype=wp.vec3),
    q1: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    q0[idx[i]] = pos[row, i]
    q1[idx[i]] = pos[row, i]


def _cull_body(body_frames, body_faces, garment_rest, attach_tri, distance):
    """Keep the body faces with a vertex that comes within ``distance`` of the garment's frame-0
    bounding box in any frame (and the attachment triangles); compact the vertices. Returns
    (frames, faces, attach_tri).

    The box, not the garment's vertices: a flared skirt's legs sit well inside it but far from
    every cloth vertex, and a cull by vertex distance dropped them (the cloth then fell into the
    legs, 4-6 cm deep, in the first generated capture)."""
    lo = garment_rest.min(axis=0) - distance
    hi = garment_rest.max(axis=0) + distance
    inside = np.all((body_frames >= lo) & (body_frames <= hi), axis=2)  # (N, Vb)
    near_v = inside.any(axis=0)
    keep = near_v[body_faces].any(axis=1)
    keep[attach_tri] = True
    if keep.all():
        return body_frames, body_faces, attach_tri
    if not keep.any():  # nothing of the body near the garment
        return body_frames[:, :0], body_faces[:0], attach_tri
    faces = body_faces[keep]
    used = np.unique(faces)
    remap = -np.ones(body_frames.shape[1], dtype=np.int64)
    remap[used] = np.arange(len(used))
    face_remap = -np.ones(len(body_faces), dtype=np.int64)
    face_remap[np.nonzero(keep)[0]] = np.arange(int(keep.sum()))
    return body_frames[:, used], remap[faces], face_remap[attach_tri]


# ----------------------------------------------------------------------------------------------


def simulate_ground_truth(
    body_frames,
    body_faces,
    garment_rest,
    garment_faces,
    attach_vertex_ids,
    attach_body_tri,
    attach_bary,
    fps: float,
    material: dict | None = None,
    substeps: int = 20,
    device: str = "cpu",
    progress: Callable[[int, int], None] | None = None,
    *,
    iterations: int = 10,
    settle_frames: int = 0,
    detect_every: int = 0,
    max_speed: float = 3.0,
    body_cull_distance: float | None = 0.15,
    contact_buffer: tuple[int, int] = (16, 32),
    use_graph: bool = True,
    seed: int = 0,
) -> GroundTruthResult:
    """Simulate the garment on a moving body with Newton's VBD cloth solver.

    Args:
        body_frames: (N, Vb, 3) body vertex positions per frame [m], Y up.
        body_faces: (Fb, 3) body triangles (one topology for all frames).
        garment_rest: (V, 3) garment at frame 0, placed around ``body_frames[0]``; it is both
            the rest shape of the cloth and the initial state (zero velocity).
        garment_faces: (T, 3) garment triangles.
        attach_vertex_ids: (A,) garment vertices that follow the body (waistband, collar).
        attach_body_tri: (A,) body triangle each of them rides on.
        attach_bary: (A, 3) barycentric coordinates on that triangle.
        fps: capture frame rate; one frame is 1/fps s of simulated time.
        material: overrides of :data:`DEFAULT_MATERIAL` (unknown keys raise).
        substeps: VBD steps per frame (dt = 1 / (fps * substeps)).
        device: ``"cpu"`` or ``"cuda"`` / ``"cuda:0"``.
        progress: called as ``progress(frames_done, frames_total)`` after each output frame.
        iterations: VBD iterations per step.
        settle_frames: frames simulated with the body held at ``body_frames[0]`` before frame 0
            is recorded (lets the rest shape drape under gravity); 0 records the rest shape as
            frame 0.
        detect_every: when VBD's contact detection runs. 0 (default): once per step, before
            it (``PRE_INIT``); k > 0: also before every k-th VBD iteration; -1: Newton's default
            (before and after the inertial initialisation, twice the detection cost). The
            penetration-free truncation (DAT) bounds each particle's move between detections
            (see ``max_speed``), so one detection per step loses nothing at the step sizes used
            here, and detection is the most expensive part of a step.
        max_speed: fastest garment speed [m/s] the contact set-up must allow. VBD's
            penetration-free truncation (DAT) caps a particle's move per step at
            0.5 x 0.85 x (contact_margin + contact_gap); the contact gap is widened so that this
            cap is at least ``max_speed * dt`` (else a falling or spinning garment is
            artificially slowed). The widened gap is recorded in ``solver``.
        body_cull_distance: body faces none of whose vertices comes within this distance [m]
            of a garment vertex in the first frame are left out of the Newton model (they
            would only cost collision queries). ``None`` keeps the whole body. The garment
            rides on the body, so the body parts near it in the first frame are the ones it
            can touch; raise it for motions that bring far body parts into the garment.
        contact_buffer: per-vertex vertex-triangle and per-edge edge-edge contact capacities
            of VBD (pairs beyond them are dropped; the kernels' cost grows with them).
        use_graph: capture one frame's launches in a Warp graph after the first frame and
            replay it (CPU and CUDA); falls back to eager launches if capture fails.
        seed: recorded only (VBD is deterministic on CPU; kept for provenance).

    Returns:
        :class:`GroundTruthResult`; ``.positions`` is (N, V, 3) float32.

    Raises:
        ValueError: bad input (shapes, ranges, NaN).
        GroundTruthError: a frame became non-finite (reported with its index, never written).
    """
    body_frames = np.asarray(body_frames, dtype=np.float64)
    body_faces = np.asarray(body_faces, dtype=np.int64)
    garment_rest = np.asarray(garment_rest, dtype=np.float64)
    garment_faces = np.asarray(garment_faces, dtype=np.int64)
    ids = np.asarray(attach_vertex_ids, dtype=np.int64).reshape(-1)
    tri = np.asarray(attach_body_tri, dtype=np.int64).reshape(-1)
    bary = np.asarray(attach_bary, dtype=np.float64).reshape(-1, 3)
    substeps = int(substeps)
    _check_inputs(body_frames, body_faces, garment_rest, garment_faces, ids, tri, bary, fps, substeps)
    mat = resolve_material(material)
    n_body_faces_in = len(body_faces)
    if body_cull_distance is not None:
        body_frames, body_faces, tri = _cull_body(body_frames, body_faces, garment_rest, tri,
                                                  float(body_cull_distance))

    import newton

    t_start = time.perf_counter()
    wp.init()
    dev = wp.get_device(device)

    n_frames, nb = body_frames.shape[:2]
    ng = garment_rest.shape[0]
    attach = _Attachment(body_frames[0], body_faces, garment_rest, ids, tri, bary)

    builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -GRAVITY, 0.0))
    # garment first: particles [0, ng)
    builder.add_cloth_mesh(
        pos=wp.vec3(0.0, 0.0, 0.0),
        rot=wp.quat_identity(),
        scale=1.0,
        vel=wp.vec3(0.0, 0.0, 0.0),
        vertices=[wp.vec3(*p) for p in garment_rest],
        indices=garment_faces.reshape(-1).tolist(),
        density=mat["density"],
        tri_ke=mat["stretch_stiffness"],
        tri_ka=mat["area_stiffness"],
        tri_kd=mat["stretch_damping"],
        edge_ke=mat["bend_stiffness"],
        edge_kd=mat["bend_damping"],
        particle_radius=mat["contact_margin"],
        label="garment",
    )
    # body: particles [ng, ng + nb), all kinematic; its own elasticity never acts (inactive).
    if len(body_faces):
        builder.add_cloth_mesh(
            pos=wp.vec3(0.0, 0.0, 0.0),
            rot=wp.quat_identity(),
            scale=1.0,
            vel=wp.vec3(0.0, 0.0, 0.0),
            vertices=[wp.vec3(*p) for p in body_frames[0]],
            indices=body_faces.reshape(-1).tolist(),
            density=1.0,
            tri_ke=1.0,
            tri_ka=1.0,
            tri_kd=0.0,
            edge_ke=0.0,
            edge_kd=0.0,
            particle_radius=mat["contact_margin"],
            label="body",
        )
    builder.color()
    model = builder.finalize(device=dev)
    model.soft_contact_ke = mat["contact_stiffness"]
    model.soft_contact_kd = mat["contact_damping"]
    model.soft_contact_mu = mat["friction"]

    kin_idx = np.concatenate([ids, ng + np.arange(nb)]).astype(np.int32)
    flags = model.particle_flags.numpy()
    flags[kin_idx] = flags[kin_idx] & ~int(newton.ParticleFlags.ACTIVE)
    model.particle_flags = wp.array(flags, dtype=wp.int32, device=dev)

    dt = 1.0 / (float(fps) * substeps)
    dat_relax = 0.85
    gap = max(mat["contact_gap"], float(max_speed) * dt / (0.5 * dat_relax) - mat["contact_margin"])
    speed_cap = 0.5 * dat_relax * (mat["contact_margin"] + gap) / dt

    Slot = newton.solvers.SolverBase.CollisionSlot
    Freq = newton.solvers.SolverBase.CollisionFrequencyType
    if int(detect_every) > 0:
        sched = dict(
            collision_frequency={Slot.SOFT_SELF_CONTACT: int(detect_every)},
            collision_frequency_type={Slot.SOFT_SELF_CONTACT: Freq.ITERATIONS},
        )
    elif int(detect_every) == 0:
        sched = dict(collision_frequency_type={Slot.SOFT_SELF_CONTACT: Freq.PRE_INIT})
    else:
        sched = {}  # Newton's default (before and after initialisation)
    solver = newton.solvers.SolverVBD(
        model,
        **sched,
        iterations=int(iterations),
        particle_enable_self_contact=True,
        particle_self_contact_margin=mat["contact_margin"],
        particle_self_contact_gap=gap,
        dat_conservative_bound_relaxation=dat_relax,
        particle_rest_shape_contact_exclusion_radius=_EXCLUSION_RADIUS,
        particle_vertex_contact_buffer_size=int(contact_buffer[0]),
        particle_edge_contact_buffer_size=int(contact_buffer[1]),
    )
    # Body-body contact pairs are useless (both sides kinematic) but, on a finely tessellated
    # body, they are most of the candidate pairs and overflow the per-vertex contact buffers.
    # VBD filters a pair when its distance in a reference configuration is below
    # `particle_rest_shape_contact_exclusion_radius`; give it a reference in which the body is
    # shrunk to a sub-millimetre copy 3 m away: body-body pairs fall under the radius, body-
    # garment pairs are metres apart, and garment-garment pairs keep their true rest distance
    # (only pairs closer than _EXCLUSION_RADIUS at rest are dropped).
    ref = garment_rest
    if nb:
        ref = np.concatenate([
            garment_rest,
            (body_frames[0] - body_frames[0].mean(axis=0)) * _BODY_REF_SCALE
            + garment_rest.mean(axis=0) + np.array([0.0, 0.0, 3.0]),
        ])
    ref = ref.astype(np.float32)
    body_filter = False
    if hasattr(solver, "particle_q_rest") and hasattr(solver, "particle_rest_shape_contact_exclusion_radius"):
        solver.particle_q_rest = wp.array(ref, dtype=wp.vec3, device=dev)
        body_filter = True

    state0 = model.state()
    state1 = model.state()
    control = model.control()

    kin_idx_wp = wp.array(kin_idx, dtype=wp.int32, device=dev)
    # kinematic positions of every substep of the current frame, (substeps, K)
    kin_frame_wp = wp.zeros((substeps, len(kin_idx)), dtype=wp.vec3, device=dev)
    q_home = state0.particle_q

    def kinematic_positions(body: np.ndarray) -> np.ndarray:
        a = attach.positions(body) if len(ids) else np.zeros((0, 3))
        return np.concatenate([a, body], axis=0).astype(np.float32)

    def substep_launches():
        """Launch sequence of one frame (graph-capturable: no host reads or allocations)."""
        nonlocal state0, state1
        for s in range(substeps):
            wp.launch(_scatter_kinematic, dim=len(kin_idx), inputs=[kin_idx_wp, kin_frame_wp, s],
                      outputs=[state0.particle_q, state1.particle_q], device=dev)
            state0.clear_forces()
            solver.step(state0, state1, control, None, dt)
            state0, state1 = state1, state0
        if state0.particle_q.ptr != q_home.ptr:  # odd substeps: bring the result home
            wp.copy(state1.particle_q, state0.particle_q)
            wp.copy(state1.particle_qd, state0.particle_qd)
            state0, state1 = state1, state0

    # initial state: garment rest with the band at its prescribed place
    kin_frame_wp.assign(np.repeat(kinematic_positions(body_frames[0])[None], substeps, axis=0))
    wp.launch(_scatter_kinematic, dim=len(kin_idx), inputs=[kin_idx_wp, kin_frame_wp, 0],
              outputs=[state0.particle_q, state1.particle_q], device=dev)
    state0.particle_qd.zero_()
    state1.particle_qd.zero_()

    out = np.empty((n_frames, ng, 3), dtype=np.float32)
    t_setup = time.perf_counter() - t_start
    step_time = 0.0
    graph = None
    frames_run = 0
    graph_used = False

    def advance(b0: np.ndarray, b1: np.ndarray, label: str):
        nonlocal step_time, graph, frames_run, graph_used
        t0 = time.perf_counter()
        a = (np.arange(1, substeps + 1) / substeps)[:, None, None]
        kin_frame_wp.assign(np.stack([kinematic_positions(x) for x in (1.0 - a) * b0 + a * b1]))
        solver.rebuild_bvh(state0)
        if graph is not None:
            wp.capture_launch(graph)
        elif use_graph and frames_run >= 1:
            # the first frame ran eagerly (lazy allocations); capture the launches of one frame
            # once and replay it: on CPU this removes Python launch overhead (~0.5 ms a launch)
            try:
                with wp.ScopedCapture(device=dev) as cap:
                    substep_launches()
                graph = cap.graph
                graph_used = True
                wp.capture_launch(graph)
            except Exception:  # pragma: no cover - capture unsupported: stay eager
                graph = None
                _reset_to_home()
                substep_launches()
        else:
            substep_launches()
        frames_run += 1
        wp.synchronize_device(dev)
        q = state0.particle_q.numpy()[:ng].copy()
        step_time += time.perf_counter() - t0
        if not np.all(np.isfinite(q)):
            raise GroundTruthError(f"Newton VBD produced non-finite garment positions at {label}")
        return q

    def _reset_to_home():
        nonlocal state0, state1
        if state0.particle_q.ptr != q_home.ptr:
            state0, state1 = state1, state0

    for k in range(int(settle_frames)):
        advance(body_frames[0], body_frames[0], f"settle frame {k}")
    out[0] = state0.particle_q.numpy()[:ng]
    if progress is not None:
        progress(1, n_frames)
    for k in range(1, n_frames):
        out[k] = advance(body_frames[k - 1], body_frames[k], f"frame {k}")
        if progress is not None:
            progress(k + 1, n_frames)

    sim_frames = (n_frames - 1) + int(settle_frames)
    # frames whose (frame-averaged) peak vertex speed came near the DAT cap: motion may be truncated
    if n_frames > 1:
        v = np.linalg.norm(np.diff(out, axis=0), axis=2).max(axis=1) * float(fps)
        near_cap = [int(k + 1) for k in np.nonzero(v > 0.9 * speed_cap)[0]]
        peak_speed = float(v.max())
    else:
        near_cap, peak_speed = [], 0.0
    solver_info = {
        "newton_version": getattr(newton, "__version__", "unknown"),
        "warp_version": wp.config.version,
        "solver": "SolverVBD",
        "fps": float(fps),
        "substeps": substeps,
        "dt": dt,
        "iterations": int(iterations),
        "detect_every": int(detect_every),
        "graph": graph_used,
        "body_body_contacts_filtered": body_filter,
        "body_cull_distance": body_cull_distance,
        "body_faces_simulated": int(len(body_faces)),
        "body_faces_input": int(n_body_faces_in),
        "contact_buffer": [int(contact_buffer[0]), int(contact_buffer[1])],
        "contact_gap_used": gap,
        "speed_cap_m_per_s": speed_cap,
        "peak_vertex_speed_m_per_s": peak_speed,
        "frames_near_speed_cap": near_cap,
        "settle_frames": int(settle_frames),
        "gravity": [0.0, -GRAVITY, 0.0],
        "up_axis": "Y",
        "device": str(dev),
        "body_kinematic": "particles with ACTIVE cleared, linear interpolation inside a frame",
        "attachment": "kinematic, barycentric point + rest offset in the triangle frame",
        "seed": int(seed),
    }
    timings = {
        "setup_s": t_setup,
        "simulate_s": step_time,
        "per_frame_s": step_time / max(sim_frames, 1),
        "frames_simulated": sim_frames,
    }
    return GroundTruthResult(positions=out, material=mat, solver=solver_info, timings=timings)
