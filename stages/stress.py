"""Stage `stress`: the hard-case stability suite (issue 5, item 3) and its success table.

Each case is a small scene built from the procedural mannequin (stages.capture) and a garment
(the skirt by default) at a low resolution, simulated with `solver.mpm.simulate_garment` the way
the `simulate` stage calls it (default SolverConfig, start-up push-out on). A case succeeds by
DESIGN.md's definition, checked by the solver on every frame (every frame finite, no non-attached
garment vertex deeper than one dx inside the body, no edge beyond 3x its rest length), and only if
the scene really is the hard case it claims to be (the "premise": e.g. the body really teleports
10 cm, the spin really reaches 2 turns/s); a premise that does not hold fails the case too,
so a suite that silently stopped testing something cannot pass.

    run_stress_suite(cases=None, device="cpu", scale="ci", progress=None, **overrides) -> dict

returns (and the stage writes as ``stress.json``)::

    {"cases": [{"name", "ok", "frames", "failed_frame", "reason", "max_edge_stretch",
                "max_depth_m", "substeps_taken", "wall_s", ...}, ...],
     "success_rate": n_ok / n_cases, ...settings...}

Every failure is reported with its frame and reason (all failed frames under ``failures``);
an exception inside a case is a failed case with the exception as its reason, never hidden.
See docs/stress.md for the cases and the two scales ("ci": seconds a case on one CPU core;
"full": the demo resolution and a 1000-frame run, for a GPU).
"""
from __future__ import annotations

import dataclasses
import json
import math
import platform
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from pipeline.stage import Stage, StageError, register

OUTPUT = "stress.json"
FPS = 25.0
STRETCH_LIMIT = 3.0  # DESIGN.md: no edge beyond 3x rest (the solver checks it; kept for the docs)

# Settings of the two scales. "ci" keeps every case to seconds on one CPU core (Warp's CPU
# backend is single-threaded): a ~190-vertex skirt, a coarser (5k-triangle) body, dx = 5 cm.
# "full" is a production-like resolution (2.9k-vertex skirt, 14k-triangle body, dx = 1.5 cm,
# 100 substeps requested as the simulate stage does) and 1000 frames for the long run.
SCALES: dict[str, dict[str, Any]] = {
    "ci": dict(dx=0.05, substeps=10, garment_resolution=0.25, body_spacing=0.03, long_run_frames=100),
    # full: dx 1.5 cm, finer than the 2.9k-vertex skirt's 2.1 cm median edge (solver/mpm/resolution.py)
    "full": dict(dx=0.015, substeps=100, garment_resolution=1.0, body_spacing=0.0185, long_run_frames=1000),
}


@dataclass(frozen=True)
class Settings:
    scale: str = "ci"
    device: str = "cpu"
    dx: float = 0.05
    substeps: int = 10
    garment: str = "skirt"
    garment_resolution: float = 0.25
    body_spacing: float = 0.03
    frames: int = 0  # 0: each case's own frame count for the scale
    long_run_frames: int = 100


@dataclass
class Scene:
    """What one case simulates: simulate_garment's arguments plus what the premise checks need."""

    rest: Any  # (V, 3)
    faces: Any  # (T, 3)
    attachment: Any  # (vertex_ids, body_tri_ids, barycentrics) or None
    body_faces: Any  # (Fb, 3)
    body_frames: Any  # (N, Vb, 3), N = simulated frames + 1 (frame 0 is the start state)
    material: Any  # GarmentMaterial
    initial: Any = None  # (V, 3) start positions (default: rest)
    substeps: int | None = None  # requested substeps override (the 1-substep case)
    resolve_initial_penetration: bool = True  # as the simulate stage calls the solver
    config: Any = None  # SolverConfig override (only injected test cases use one)
    facts: dict = field(default_factory=dict)  # measured facts about the scene (in the JSON)
    premise: list = field(default_factory=list)  # scene-side problems: the case is not what it claims
    warnings: list = field(default_factory=list)  # scene-side oddities that are not failures by DESIGN


@dataclass(frozen=True)
class StressCase:
    """A hard case: `build(settings, frames) -> Scene`; `check(scene, result, settings) -> [problems]`
    adds case-specific requirements on the result (e.g. the solver must have subdivided)."""

    name: str
    description: str
    build: Callable
    frames_ci: int
    frames_full: int
    check: Callable | None = None

    def frames(self, settings: Settings) -> int:
        if self.name == "long_run":
            return settings.long_run_frames
        if settings.frames:
            return settings.frames
        return self.frames_ci if settings.scale == "ci" else self.frames_full


# ---- scene pieces ------------------------------------------------------------------------


def _body(variant: str, settings: Settings):
    from stages.capture import make_mannequin

    return make_mannequin(variant, spacing=settings.body_spacing)


def _garment(body, settings: Settings):
    from stages.capture import make_garment

    return make_garment(settings.garment, body, resolution=settings.garment_resolution)


def _motion(body, name: str, frames: int, **params):
    from stages.capture import make_motion

    motion = make_motion(name, frames + 1, FPS, rest_local=body.rest_transforms, **params)
    return motion, body.pose(motion.local_transforms)


def _material(scale_e: float = 1.0):
    from solver.mpm import GarmentMaterial

    mat = GarmentMaterial()
    return mat.replace(youngs_modulus=mat.youngs_modulus * scale_e) if scale_e != 1.0 else mat


def _attachment(garment):
    a = garment.attachment
    return (a.vertex_ids, a.body_faces, a.barycentric, a.normal_offset)


def _scene(body, garment, frames, material=None, **kw) -> Scene:
    return Scene(rest=garment.vertices, faces=garment.faces, attachment=_attachment(garment),
                 body_faces=body.faces, body_frames=frames, material=material or _material(), **kw)


def _base_facts(body, garment, motion_name: str, **extra) -> dict:
    facts = dict(motion=motion_name, body_variant=body.variant, body_triangles=int(len(body.faces)),
                 garment_vertices=int(len(garment.vertices)), garment_triangles=int(len(garment.faces)),
                 attached_vertices=int(len(garment.attachment.vertex_ids)))
    facts.update(extra)
    return facts


def start_depths(body_faces, body_x, points, device: str = "cpu"):
    """Depth [m] of each point inside the body mesh (0 outside), by the solver's own
    winding-number probe, so the premise and the per-frame check measure the same thing."""
    import numpy as np
    import warp as wp

    from solver.mpm.simulate import BodyDepthProbe

    probe = BodyDepthProbe(np.asarray(body_faces), len(body_x), device)
    return probe.depths(np.asarray(body_x), wp.array(np.asarray(points, np.float32), dtype=wp.vec3, device=device))


# ---- the cases ----------------------------------------------------------------------------


MIN_BURIED_SHARE = 0.02  # share of body faces inside another body part for the case to count


def buried_faces(body_faces, body_x, device: str = "cpu") -> int:
    """Body faces that lie inside another part of the body: a point 2 mm out along the face's
    normal from its centroid is still inside the body (0 for a body that does not overlap itself)."""
    import numpy as np

    tri = np.asarray(body_x, np.float64)[np.asarray(body_faces)]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
    probe_points = tri.mean(axis=1) + 0.002 * normal
    return int((start_depths(body_faces, body_x, probe_points, device) > 0.0).sum())


def build_self_intersecting(settings: Settings, n: int) -> Scene:
    body = _body("interpenetrating", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "walk", n)
    scene = _scene(body, garment, frames)
    buried = buried_faces(body.faces, frames[0], settings.device)
    scene.facts = _base_facts(body, garment, "walk", buried_body_faces=buried,
                              buried_body_face_share=buried / max(len(body.faces), 1))
    if buried < MIN_BURIED_SHARE * len(body.faces):
        scene.premise.append(f"only {buried} of {len(body.faces)} body faces lie inside another body part "
                             f"(< {MIN_BURIED_SHARE:.0%}): the body hardly overlaps itself")
    return scene


def build_fast_spin(settings: Settings, n: int) -> Scene:
    from stages.capture import yaw_turns_per_second

    body = _body("default", settings)
    garment = _garment(body, settings)
    # In "ci" the yaw rate ramps up over 0.1 s instead of 0.3 s so that a few frames reach it.
    blend = 0.1 if settings.scale == "ci" else 0.3
    motion, frames = _motion(body, "fast_spin", n, turns_per_second=2.0, blend_in=blend)
    rate = yaw_turns_per_second(motion.world_transforms(), FPS)
    peak = float(rate.max()) if rate.size else 0.0
    scene = _scene(body, garment, frames)
    scene.facts = _base_facts(body, garment, "fast_spin", peak_turns_per_second=peak,
                              frames_at_2_turns_per_second=int((rate >= 2.0 - 1e-3).sum()))
    if peak < 2.0 - 1e-3:
        scene.premise.append(f"the body spins at most {peak:.2f} turns/s (< 2)")
    return scene


def build_jump(settings: Settings, n: int) -> Scene:
    import numpy as np

    body = _body("default", settings)
    garment = _garment(body, settings)
    # "ci" starts the crouch at once (take-off at 0.35 s, landing at 0.77 s) so ~22 frames hold
    # the take-off, the flight and the landing; "full" plays the default jump.
    params = {"crouch_at": 0.0} if settings.scale == "ci" else {}
    motion, frames = _motion(body, "jump", n, **params)
    feet = frames[:, :, 1].min(axis=1) - frames[0, :, 1].min()  # lowest body point above the start's
    top = int(np.argmax(feet))
    peak = float(feet[top])
    air = np.flatnonzero(feet > 0.02)
    down = np.flatnonzero(feet[top:] <= 0.02)
    landed = bool(down.size)
    scene = _scene(body, garment, frames)
    scene.facts = _base_facts(body, garment, "jump", feet_peak_height_m=peak, landed=landed,
                              peak_frame=top, first_airborne_frame=int(air[0]) if air.size else None,
                              landing_frame=int(top + down[0]) if down.size else None)
    if peak < 0.1:
        scene.premise.append(f"the feet leave the ground by only {peak * 100:.1f} cm (< 10 cm)")
    if not landed:
        scene.premise.append("the run ends before the body lands")
    return scene


def build_teleport(settings: Settings, n: int) -> Scene:
    import numpy as np

    body = _body("default", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "idle", n)
    at = max(1, (n + 1) // 2)
    frames = frames.copy()
    frames[at:] += np.array([0.10, 0.0, 0.0])  # tracking glitch: 10 cm sideways between two frames
    jump = float(np.linalg.norm(frames[at] - frames[at - 1], axis=1).min()) if n >= 1 else 0.0
    scene = _scene(body, garment, frames)
    scene.facts = _base_facts(body, garment, "idle", teleport_frame=at, teleport_m=jump,
                              teleport_speed_m_s=jump * FPS)
    if jump < 0.1 - 1e-9:
        scene.premise.append(f"the body moves only {jump * 100:.1f} cm between frames {at - 1} and {at}")
    return scene


def _push_inside(body, x, movable, depth: float):
    """Move the `movable` points that lie within 5 cm of the body to `depth` below its surface
    (along the analytic SDF gradient; a few Newton steps)."""
    import numpy as np

    x = np.array(x, np.float64)
    near = movable & (body.sdf(x) < 0.05)
    p = x[near]
    eps = 1e-4
    for _ in range(4):
        s = body.sdf(p)
        grad = np.stack([(body.sdf(p + eps * e) - body.sdf(p - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
        grad /= np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
        p = p - (s + depth)[:, None] * grad
    x[near] = p
    return x, int(near.sum())


def build_inside(settings: Settings, n: int) -> Scene:
    import numpy as np

    body = _body("default", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "idle", n)
    movable = np.ones(len(garment.vertices), bool)
    movable[garment.attachment.vertex_ids] = False
    start, moved = _push_inside(body, garment.vertices, movable, 0.02)
    depth = start_depths(body.faces, frames[0], start, settings.device)
    scene = _scene(body, garment, frames, initial=start)
    scene.facts = _base_facts(body, garment, "idle", vertices_moved_inside=moved,
                              start_depth_max_m=float(depth.max()),
                              start_vertices_inside=int((depth > 0).sum()),
                              start_vertices_1cm_inside=int((depth > 0.01).sum()))
    if depth.max() < 0.015:
        scene.premise.append(f"the garment starts only {depth.max() * 100:.1f} cm inside the body (< 2 cm)")
    return scene


def triangle_quality(v, f):
    """Shortest altitude / longest edge of each triangle (0 for zero area)."""
    import numpy as np

    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    longest = np.max(np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                               np.linalg.norm(a - c, axis=1)]), axis=0)
    return area2 / np.maximum(longest, 1e-30) ** 2  # altitude onto the longest edge / its length


def build_degenerate(settings: Settings, n: int) -> Scene:
    import numpy as np

    body = _body("default", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "walk", n)
    v = np.array(garment.vertices, np.float64)
    f = np.array(garment.faces, np.int64)
    attached = np.zeros(len(v), bool)
    attached[garment.attachment.vertex_ids] = True
    free = np.flatnonzero(~attached)
    # A sliver inside the mesh: a free vertex moved onto the midpoint of the opposite edge of one
    # of its triangles (10 um off it along the normal), so that triangle is 10 um high.
    k2 = int(free[len(free) // 4])
    tri = f[np.flatnonzero(np.any(f == k2, axis=1))[0]]
    a, b = [int(i) for i in tri if i != k2]
    normal = np.cross(v[a] - v[k2], v[b] - v[k2])
    normal /= np.linalg.norm(normal)
    v[k2] = 0.5 * (v[a] + v[b]) + 1e-5 * normal
    # A zero-area triangle (two coincident points and a free vertex) and a sliver hanging off the
    # mesh (a point 1 um off an edge), away from the squashed vertex.
    busy = set(np.unique(f[np.any(f == k2, axis=1)]).tolist())
    k = next(int(i) for i in free[len(free) // 2:] if int(i) not in busy)
    j = next(int(i) for i in np.unique(f[np.any(f == k, axis=1)]) if i != k and not attached[i] and int(i) not in busy)
    m = len(v)
    up = np.cross(v[j] - v[k], [0.0, 0.0, 1.0])
    up /= max(np.linalg.norm(up), 1e-12)
    v = np.concatenate([v, v[[k]], v[[k]] + [1e-7, 0.0, 0.0], v[[j]] + 1e-6 * up[None]])
    f = np.concatenate([f, [[m, m + 1, k]], [[k, j, m + 2]]])
    q = triangle_quality(v, f)
    scene = Scene(rest=v, faces=f, attachment=_attachment(garment), body_faces=body.faces,
                  body_frames=frames, material=_material())
    zero = int((q < 1e-8).sum())
    sliver = int(((q >= 1e-8) & (q < 0.05)).sum())
    scene.facts = _base_facts(body, garment, "walk", garment_vertices=int(len(v)), garment_triangles=int(len(f)),
                              zero_area_triangles=zero, sliver_triangles=sliver, min_quality=float(q.min()))
    if zero < 1 or sliver < 1:
        scene.premise.append(f"the garment has {zero} zero-area and {sliver} sliver triangles (want >= 1 each)")
    return scene


def _build_e(scale_e: float, motion_name: str):
    def build(settings: Settings, n: int) -> Scene:
        body = _body("default", settings)
        garment = _garment(body, settings)
        motion, frames = _motion(body, motion_name, n)
        mat = _material(scale_e)
        scene = _scene(body, garment, frames, material=mat)
        scene.facts = _base_facts(body, garment, motion_name, youngs_modulus_pa=float(mat.youngs_modulus),
                                  youngs_modulus_scale=scale_e)
        return scene

    return build


def build_one_substep(settings: Settings, n: int) -> Scene:
    body = _body("default", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "walk", n)
    scene = _scene(body, garment, frames, substeps=1)
    scene.facts = _base_facts(body, garment, "walk", substeps_requested=1)
    return scene


def check_subdivided(scene: Scene, result, settings: Settings) -> list[str]:
    """The solver must have sub-divided the 1-substep request by its CFL bound."""
    import numpy as np

    taken = np.asarray(result.substeps)
    problems = []
    if taken.size and taken.min() <= 1:
        problems.append(f"the solver took 1 substep in frame {int(np.argmin(taken)) + 1} (no CFL subdivision)")
    elastic = result.timing.get("elastic_dt")
    if elastic and taken.size:
        dt = (1.0 / FPS) / taken
        if np.any(dt > elastic * (1 + 1e-9)):
            bad = int(np.argmax(dt > elastic * (1 + 1e-9)))
            problems.append(f"frame {bad + 1}: dt {dt[bad]:.2e} s > elastic CFL bound {elastic:.2e} s")
    return problems


def build_long_run(settings: Settings, n: int) -> Scene:
    body = _body("default", settings)
    garment = _garment(body, settings)
    motion, frames = _motion(body, "walk", n)
    # "ci" keeps the run cheap with a soft cloth (E x 1e-2: the CFL bound then asks ~7 substeps
    # a frame instead of ~60); "full" runs the default cloth for 1000 frames.
    scale_e = 1e-2 if settings.scale == "ci" else 1.0
    mat = _material(scale_e)
    scene = _scene(body, garment, frames, material=mat)
    scene.facts = _base_facts(body, garment, "walk", youngs_modulus_scale=scale_e,
                              simulated_seconds=n / FPS, body_travel_m=float(abs(frames[-1, :, 2].mean() - frames[0, :, 2].mean())))
    return scene


CASES: dict[str, StressCase] = {c.name: c for c in [
    StressCase("self_intersecting_body", "mannequin variant 'interpenetrating' (thighs through each other, "
               "upper arms through the chest) walking", build_self_intersecting, 8, 48),
    StressCase("fast_spin", "fast_spin at 2 turns/s", build_fast_spin, 10, 48),
    StressCase("jump", "a 22 cm jump: crouch, take-off, flight and landing", build_jump, 20, 48),
    StressCase("teleport", "the body jumps 10 cm sideways between two frames (tracking glitch)",
               build_teleport, 8, 48),
    StressCase("garment_inside", "the garment's free vertices near the body start 2 cm inside it",
               build_inside, 6, 48),
    StressCase("degenerate_triangles", "zero-area and sliver triangles in the garment", build_degenerate, 6, 48),
    StressCase("soft_e", "Young's modulus at 1e-2 x the default", _build_e(1e-2, "walk"), 8, 48),
    StressCase("stiff_e", "Young's modulus at 1e2 x the default (the elastic CFL bound asks ~10x the substeps)",
               _build_e(1e2, "walk"), 3, 48),
    StressCase("one_substep", "1 substep a frame requested: the solver must subdivide by its CFL bound",
               build_one_substep, 6, 48, check=check_subdivided),
    StressCase("long_run", "a long run of walking (ci: 100 frames of a soft cloth; full: 1000 frames, default cloth)",
               build_long_run, 100, 1000),
]}


# ---- running ------------------------------------------------------------------------------


def attachment_gap(scene: Scene):
    """(max distance [m], garment vertex) between the attached vertices' start positions and where
    simulate_garment puts them: on their body triangle at the barycentric coordinates, plus the
    normal offset where the attachment carries one (a fourth array). A large gap means the band
    is snapped somewhere else in the first substep."""
    import numpy as np

    if scene.attachment is None or len(scene.attachment[0]) == 0:
        return 0.0, None
    ids, tris, bary = (np.asarray(a) for a in scene.attachment[:3])
    body_x = np.asarray(scene.body_frames[0])
    corners = body_x[np.asarray(scene.body_faces)[tris]]
    placed = np.einsum("ak,akc->ac", bary, corners)
    if len(scene.attachment) > 3:
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-20)
        placed = placed + np.asarray(scene.attachment[3], dtype=np.float64)[:, None] * normal
    start = np.asarray(scene.rest if scene.initial is None else scene.initial)[ids]
    gap = np.linalg.norm(placed - start, axis=1)
    i = int(np.argmax(gap))
    return float(gap[i]), int(ids[i])


def attachment_warnings(scene: Scene, settings: Settings, facts: dict) -> list[str]:
    gap, vertex = attachment_gap(scene)
    facts["attachment_gap_m"] = gap
    if gap > 0.5 * settings.dx:
        return [f"the solver moves attached vertex {vertex} by {gap * 100:.1f} cm (> dx/2) in the first "
                "substep: its start position is not where its attachment (body triangle, barycentric "
                "coordinates, normal offset) puts it"]
    return []

THREAD_DEPTH = 0.005  # [m] an edge deeper than this (or dx/2) inside the body at the start is threaded


def threading_warnings(scene: Scene, settings: Settings, facts: dict) -> list[str]:
    """Garment edges of the start state that pass through the body although both their ends are
    outside it (points along each edge, winding-number depth): the garment is threaded through a
    body part (e.g. a forearm hanging through a skirt's waist), a start no cloth can be in; when
    that part moves it drags the threaded cloth and the edges next to it tear. Warned above
    THREAD_DEPTH (an edge's chord over the curved body at the band's clearance sags ~1 mm into it)."""
    import numpy as np

    from solver.mpm.model import unique_edges

    x = np.asarray(scene.rest if scene.initial is None else scene.initial, np.float64)
    faces = np.asarray(scene.faces)
    if faces.size == 0 or len(scene.body_faces) == 0:
        facts["start_edge_depth_max_m"], facts["start_edges_through_body"] = 0.0, 0
        return []
    edges = unique_edges(faces)
    t = np.linspace(0.0, 1.0, 21)
    pts = x[edges[:, 0], None] * (1.0 - t[:, None]) + x[edges[:, 1], None] * t[:, None]
    depth = start_depths(scene.body_faces, scene.body_frames[0], pts.reshape(-1, 3), settings.device).reshape(len(edges), len(t))
    limit = min(THREAD_DEPTH, 0.5 * settings.dx)
    # only edges whose two ends are outside: a vertex that starts inside is the push-out's case
    ends_out = (depth[:, 0] <= limit) & (depth[:, -1] <= limit)
    per_edge = np.where(ends_out, depth[:, 1:-1].max(axis=1), 0.0)
    deepest = float(per_edge.max()) if per_edge.size else 0.0
    through = int((per_edge > limit).sum())
    facts["start_edge_depth_max_m"], facts["start_edges_through_body"] = deepest, through
    if through:
        return [f"{through} garment edge(s) pass through the body at the start (up to {deepest * 100:.1f} cm deep, "
                f"> {limit * 100:.1f} cm) with both ends outside: the garment is threaded through a body part, "
                "which drags it when it moves"]
    return []


MAX_LISTED_FAILURES = 20


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def run_case(case: StressCase, settings: Settings, progress: Callable[[int, int], None] | None = None) -> dict:
    """Build and simulate one case; never raises (an exception is the case's failure reason)."""
    import numpy as np

    t0, c0 = time.perf_counter(), time.process_time()
    n = case.frames(settings)
    entry: dict[str, Any] = {
        "name": case.name, "description": case.description, "ok": False, "frames": n,
        "failed_frame": None, "reason": "", "failures": [], "n_failed_frames": 0,
        "max_edge_stretch": None, "max_depth_m": None, "substeps_requested": settings.substeps,
        "substeps_taken": [], "warnings": [], "wall_s": 0.0, "sim_s": None, "facts": {},
    }
    try:
        from solver.mpm import simulate_garment

        scene = case.build(settings, n)
        entry["facts"] = scene.facts
        scene_warnings = (list(scene.warnings) + attachment_warnings(scene, settings, entry["facts"])
                          + threading_warnings(scene, settings, entry["facts"]))
        if scene_warnings:
            entry["scene_warnings"] = scene_warnings
        requested = scene.substeps if scene.substeps is not None else settings.substeps
        entry["substeps_requested"] = int(requested)
        result = simulate_garment(
            scene.rest, scene.faces, scene.attachment, scene.body_faces, scene.body_frames, FPS,
            [scene.material], dx=settings.dx, substeps=int(requested), device=settings.device,
            initial_vertices=scene.initial, config=scene.config,
            resolve_initial_penetration=scene.resolve_initial_penetration,
            progress=(lambda i, total: progress(i, total)) if progress else None)
        ok = np.asarray(result.ok[0], bool)
        bad = np.flatnonzero(~ok)
        failures = [{"frame": int(i), "reason": result.reasons[0][int(i)] or f"frame {int(i)}: failed"} for i in bad]
        entry.update(
            frames=int(len(ok) - 1),
            n_failed_frames=int(bad.size),
            failures=failures[:MAX_LISTED_FAILURES],
            max_edge_stretch=_finite(np.max(result.max_edge_stretch[0])),
            max_depth_m=_finite(np.max(result.max_depth[0])),
            substeps_taken=[int(s) for s in result.substeps],
            warnings=[{"frame": i, "warning": w} for i, w in enumerate(result.warnings[0]) if w][:MAX_LISTED_FAILURES],
            sim_s=float(result.timing.get("total_s", 0.0)),
            pushed_out_vertices=int(result.timing.get("pushed_out_vertices", 0)),
            elastic_dt=result.timing.get("elastic_dt"),
            grid_dims=result.timing.get("grid_dims"),
        )
        problems = list(scene.premise)
        if case.check is not None:
            problems += case.check(scene, result, settings)
        if bad.size:
            entry["failed_frame"] = int(bad[0])
            entry["reason"] = failures[0]["reason"]
            if bad.size > 1:
                entry["reason"] += f" (and {bad.size - 1} more failed frame(s))"
        if problems:
            entry["premise_problems"] = problems
            text = "case requirement not met: " + "; ".join(problems)
            entry["reason"] = f"{entry['reason']}; {text}" if entry["reason"] else text
        entry["ok"] = bool(ok.all() and not problems)
    except Exception as exc:  # noqa: BLE001 - reported, never hidden
        import traceback

        entry["ok"] = False
        entry["reason"] = f"exception: {type(exc).__name__}: {exc}"
        entry["traceback"] = traceback.format_exc(limit=6)
    entry["wall_s"] = round(time.perf_counter() - t0, 3)
    entry["cpu_s"] = round(time.process_time() - c0, 3)  # this process's CPU time (the machine may be shared)
    return entry


def resolve_settings(scale: str = "ci", device: str = "cpu", **overrides) -> Settings:
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; known: {', '.join(SCALES)}")
    values = dict(SCALES[scale])
    values.update({k: v for k, v in overrides.items() if v})  # None / 0 / "" keep the scale's value
    return Settings(scale=scale, device=device, **values)


def run_stress_suite(cases=None, device: str = "cpu", scale: str = "ci", progress=None, *,
                     dx: float | None = None, substeps: int | None = None, frames: int | None = None,
                     long_run_frames: int | None = None, garment: str | None = None,
                     garment_resolution: float | None = None, on_case=None) -> dict:
    """Run the hard-case suite; return {"cases": [...], "success_rate": ..., settings...}.

    cases: None (all, in CASES order), or a list of case names and/or StressCase objects.
    scale: "ci" (small, seconds a case on CPU) or "full" (demo resolution, 1000-frame long run).
    progress(done, total, label): frames simulated so far over all cases.
    on_case(report): after each case, the report of the cases run so far (a long run can keep
    what it has if it is stopped); report["cases_planned"] names them all.
    The keyword overrides replace the scale's values (frames: every case but long_run).
    """
    settings = resolve_settings(scale, device, dx=dx, substeps=substeps, frames=frames,
                                long_run_frames=long_run_frames, garment=garment,
                                garment_resolution=garment_resolution)
    chosen = []
    for c in (list(CASES) if cases is None else cases):
        if isinstance(c, StressCase):
            chosen.append(c)
        elif c in CASES:
            chosen.append(CASES[c])
        else:
            raise ValueError(f"unknown stress case {c!r}; known: {', '.join(CASES)}")
    total = sum(c.frames(settings) for c in chosen)
    done = 0
    rows = []
    t0 = time.perf_counter()
    for index, case in enumerate(chosen):
        label = f"{case.name} ({index + 1}/{len(chosen)})"

        def per_frame(i, _n, base=done, label=label):
            if progress is not None:
                progress(base + i, total, f"{label} frame {i}")

        if progress is not None:
            progress(done, total, label)
        rows.append(run_case(case, settings, per_frame))
        done += case.frames(settings)
        if progress is not None:
            progress(done, total, f"{label} {'ok' if rows[-1]['ok'] else 'FAILED'}")
        if on_case is not None:
            on_case(_report(rows, settings, t0, device) | {"cases_planned": [c.name for c in chosen]})
    return _report(rows, settings, t0, device)


def _report(rows: list, settings: Settings, t0: float, device: str) -> dict:
    n_ok = sum(1 for r in rows if r["ok"])
    return {
        "cases": rows,
        "success_rate": (n_ok / len(rows)) if rows else 0.0,
        "n_cases": len(rows),
        "n_ok": n_ok,
        "failed_cases": [r["name"] for r in rows if not r["ok"]],
        "scene_warnings": [f"{r['name']}: {w}" for r in rows for w in r.get("scene_warnings", [])],
        "success_definition": ("every frame finite, no non-attached garment vertex deeper than one dx "
                               "inside the body, no edge beyond 3x its rest length (DESIGN.md), and the "
                               "case's premise holds"),
        "settings": dataclasses.asdict(settings) | {"fps": FPS},
        "wall_s": round(time.perf_counter() - t0, 3),
        "device": device,
        "warp_version": _warp_version(),
        "python": platform.python_version(),
    }


def _warp_version() -> str | None:
    try:
        import warp

        return str(warp.__version__)
    except Exception:  # noqa: BLE001
        return None


# ---- the stage ----------------------------------------------------------------------------


def _scale_check(value):
    return None if value in SCALES else f"must be one of {list(SCALES)}"


def _cases_check(value):
    unknown = [c for c in value if c not in CASES]
    return f"has unknown case(s) {unknown}; known: {list(CASES)}" if unknown else None


def _non_negative(value):
    return None if value >= 0 else "must be >= 0"


@dataclass(frozen=True)
class StressParams:
    device: str = field(default="cpu", metadata={"help": "'cpu' or 'cuda[:N]'"})
    scale: str = field(default="ci", metadata={"check": _scale_check,
                                               "help": "'ci' (small, CPU seconds a case) or 'full' (demo resolution, 1000-frame run)"})
    dx: float = field(default=0.0, metadata={"check": _non_negative, "help": "grid spacing [m]; 0 = the scale's (ci 0.05, full 0.02)"})
    substeps: int = field(default=0, metadata={"check": _non_negative, "help": "substeps a frame requested (raised by the CFL bound); 0 = the scale's"})
    frames: int = field(default=0, metadata={"check": _non_negative, "help": "frames per case (not the long run); 0 = each case's for the scale"})
    long_run_frames: int = field(default=0, metadata={"check": _non_negative, "help": "frames of the long run; 0 = the scale's (ci 100, full 1000)"})
    garment: str = field(default="skirt", metadata={"choices": ("skirt", "dress", "coat")})
    garment_resolution: float = field(default=0.0, metadata={"check": _non_negative, "help": "make_garment resolution; 0 = the scale's (ci 0.25, full 1.0)"})
    cases: tuple[str, ...] = field(default=(), metadata={"check": _cases_check, "help": "cases to run; empty = all"})
    require_success: bool = field(default=False, metadata={"help": "fail the stage when a case fails (stress.json is then not published; the message lists the failures)"})


@register
class Stress(Stage):
    name = "stress"
    version = 4
    Params = StressParams
    outputs = (OUTPUT,)
    description = "hard-case stability suite: stress.json with every case's frames, failures and the success rate"

    @classmethod
    def needs(cls, params, project):
        return {}

    def run(self, ctx):
        import warp as wp

        wp.config.quiet = True
        p = ctx.params
        report = run_stress_suite(
            list(p.cases) or None, device=p.device, scale=p.scale, progress=ctx.progress, dx=p.dx,
            substeps=p.substeps, frames=p.frames, long_run_frames=p.long_run_frames, garment=p.garment,
            garment_resolution=p.garment_resolution)
        (ctx.out / OUTPUT).write_text(json.dumps(report, indent=2, default=float) + "\n")
        ctx.record(device=p.device, scale=p.scale, cases=report["n_cases"], success_rate=report["success_rate"],
                   failed_cases=report["failed_cases"])
        if p.require_success and report["failed_cases"]:
            lines = [f"{r['name']}: frame {r['failed_frame']}: {r['reason']}" for r in report["cases"] if not r["ok"]]
            raise StageError(f"stress: {len(lines)} of {report['n_cases']} case(s) failed:\n  " + "\n  ".join(lines))
