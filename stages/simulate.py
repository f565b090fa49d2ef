"""Stage `simulate[motion]`: the garment's motion for a body motion, with the fitted physics."""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field

from pipeline.stage import ProjectPath, Stage, StageError, StageOutput, positive, register
from stages.motion import motion_inputs

OUTPUT = "garment.npz"
REPORT = "simulate.json"


@dataclass(frozen=True)
class SimulateParams:
    dx: float = field(default=0.02, metadata={"check": positive, "help": "grid spacing [m]; production: garment extent / 100"})
    substeps: int = field(default=0, metadata={"check": lambda v: None if v >= 0 else "must be >= 0",
                                               "help": "substeps per frame requested (raised by the CFL bound when needed); "
                                                       "0: the ones the material was fitted with (fit.json substeps_used)"})
    device: str = field(default="cpu", metadata={"help": "'cpu' or 'cuda[:N]'"})
    max_frames: int = field(default=0, metadata={"check": lambda v: None if v >= 0 else "must be >= 0 (0 = all frames)",
                                                 "help": "simulate only the first N frames of each motion (0 = all)"})
    train_clip: str = "train"
    start_velocity: bool = field(default=True, metadata={"help": "start a capture motion's garment with the velocity of its first "
                                                                 "tracked frames (a clip seldom starts at rest); off: at rest"})
    allow_failed_frames: bool = field(default=False, metadata={"help": "publish even if a frame fails the success checks (the failures are recorded)"})
    scene: str = field(default="", metadata={"help": "USD file (relative to the project) whose meshes collide with the garment "
                                                     "besides the body: a chair, a floor (static or animated); empty = none"})


def material_from_fit(fit_dir, **overrides):
    from stages.garment import physics_to_material

    physics = json.loads((fit_dir / "physics.json").read_text())
    return physics_to_material(physics["physics"], body_friction=physics.get("body_friction"), **overrides)


def simulated_params(sim_dir) -> dict:
    """A simulate task's parameters as it ran them: substeps 0 ("the fit's") resolved to the count used."""
    params = dict(json.loads((sim_dir / "avatarbake.provenance.json").read_text())["params"])
    if not params.get("substeps") and (sim_dir / REPORT).exists():
        params["substeps"] = int(json.loads((sim_dir / REPORT).read_text())["substeps_requested"])
    return params


def _fit_settings(fit_dir) -> tuple[float | None, int | None]:
    """(dx, substeps) the material was fitted at, from fit.json (None where it does not say)."""
    path = fit_dir / "fit.json"
    fit = json.loads(path.read_text()) if path.exists() else {}
    return fit.get("dx"), fit.get("substeps_used")


def fitted_substeps(fit_dir) -> int | None:
    return _fit_settings(fit_dir)[1]


def scene_timing(timing: dict) -> tuple[dict, dict]:
    """A solver run's timing dict split into what the scene and settings determine (grid size,
    collider samples, retries: stage output) and clock readings (keys ending in _s: the
    provenance file, so that two runs of the same inputs write the same bytes)."""
    clock = {k: v for k, v in timing.items() if k.endswith("_s")}
    return {k: v for k, v in timing.items() if k not in clock}, clock


def fit_settings_mismatch(fit_dir, dx: float, substeps: int) -> str | None:
    """Why the fitted material may not hold at these settings, or None.

    The MPM's own numerical damping grows with the number of grid transfers (substeps) and with
    the grid spacing against the mesh's edge length, so a material fitted at one dx and time step
    predicts best at that dx and time step (docs/physics-transfer.md)."""
    fit_dx, fit_steps = _fit_settings(fit_dir)
    if fit_dx is None or fit_steps is None:
        return None
    if abs(fit_dx - dx) <= 1e-9 * max(dx, 1e-12) and int(fit_steps) == int(substeps):
        return None
    return (f"the material was fitted at dx {fit_dx:g} m with {fit_steps} substeps a frame, and this motion is "
            f"simulated at dx {dx:g} m with {substeps}: the solver's numerical damping depends on both, so the "
            f"fit holds best at its own settings. Set [simulate] dx and substeps to the fit's, or refit at these "
            f"([fit_physics] dx, substeps)")


@register
class Simulate(Stage):
    name = "simulate"
    version = 8
    Params = SimulateParams
    fan_out = "motion"
    outputs = (OUTPUT, REPORT)
    description = "MPM garment simulation for one motion with the fitted physics"

    @classmethod
    def needs(cls, params, project, motion=None):
        scene = {"scene": ProjectPath(params.scene)} if params.scene else {}
        return {"ingest": StageOutput("ingest"), "fit": StageOutput("fit_physics"), **motion_inputs(motion), **scene}

    def run(self, ctx):
        import numpy as np

        from solver.mpm import simulate_garment
        from stages.ingest import load_ingested
        from stages.motion import attachment_of, garment_rest, load_motion

        p = ctx.params
        cap = load_ingested(ctx.input("ingest"))
        motion = load_motion(cap, ctx.motion, ctx.inputs, p.train_clip, p.max_frames)
        material = material_from_fit(ctx.input("fit"))
        n = len(motion.body_frames)
        collider_faces, collider_frames, closed, scene_info = cap["body_faces"], motion.body_frames, None, None
        if p.scene:
            from solver.mpm.scene import append_colliders
            from usd_io.scene import SceneColliderError, read_scene_colliders

            seconds = (motion.frame_start + np.arange(n)) / motion.fps  # time code = frame at fps
            try:
                sc = read_scene_colliders(ctx.input("scene"), seconds=seconds)
            except SceneColliderError as exc:
                raise StageError(f"[simulate] scene: {exc}") from None
            collider_faces, collider_frames, closed = append_colliders(cap["body_faces"], motion.body_frames,
                                                                       sc.faces, sc.points)
            scene_info = {"path": p.scene, "meshes": sc.prims, "faces": int(sc.faces.shape[0]),
                          "animated": sc.animated, "conversion": sc.conversion}
        from solver.mpm.resolution import resolution_warning

        rest = garment_rest(cap, p.train_clip)
        coarse = resolution_warning(rest, cap["garment_faces"], p.dx)
        if coarse:
            print(f"warning: [simulate] {coarse}", file=sys.stderr)
        substeps = p.substeps or fitted_substeps(ctx.input("fit")) or 100
        mismatch = fit_settings_mismatch(ctx.input("fit"), p.dx, substeps)
        if mismatch:
            print(f"warning: [simulate] {mismatch}", file=sys.stderr)
        start_velocity = motion.start_velocity(p.start_velocity)
        result = simulate_garment(
            rest, cap["garment_faces"], attachment_of(cap), collider_faces,
            collider_frames, motion.fps, [material], dx=p.dx, substeps=substeps, device=p.device,
            initial_vertices=motion.garment_start, initial_velocities=start_velocity,
            resolve_initial_penetration=True, progress=lambda i, total: ctx.progress(i, total, f"frame {i}/{total}"), closed_body_faces=closed)
        ok = result.ok[0]
        failures = [{"frame": motion.frame_start + i, "reason": result.reasons[0][i]}
                    for i in range(n) if not ok[i]]
        report = {
            "motion": ctx.motion["name"], "frames": n, "frame_start": motion.frame_start,
            "fps": motion.fps, "dx": p.dx, "substeps_requested": substeps,
            "start": "tracked velocity" if start_velocity is not None else "rest",
            "substeps_taken": result.substeps.tolist(), "success": bool(ok.all()),
            "failures": failures, "max_edge_stretch": float(result.max_edge_stretch[0].max()),
            "max_depth_m": float(result.max_depth[0].max()), "solver": scene_timing(result.timing)[0],
            "device": p.device, "material": material.__dict__ if hasattr(material, "__dict__") else str(material),
            "scene": scene_info, "resolution_warning": coarse, "fit_settings_warning": mismatch,
        }
        (ctx.out / REPORT).write_text(json.dumps(report, indent=2, default=float))
        if failures and not p.allow_failed_frames:
            first = failures[0]
            raise StageError(f"motion {ctx.motion['name']!r}: {len(failures)} frame(s) failed; first at "
                             f"frame {first['frame']}: {first['reason']} (set [simulate] "
                             f"allow_failed_frames = true to publish anyway)")
        from stages.npz import save_npz

        save_npz(ctx.out / OUTPUT, dict(positions=result.positions[0].astype(np.float32),
                     velocities=result.velocities[0].astype(np.float32),
                     body_vertices=motion.body_frames.astype(np.float32),
                     local_transforms=(motion.local_transforms if motion.local_transforms is not None
                                       else np.zeros((0, 0, 4, 4))),
                     frame_start=np.int64(motion.frame_start), fps=np.float64(motion.fps), ok=ok))
        clock = scene_timing(result.timing)[1]
        ms = 1000 * float(np.median(clock["frame_s"][1:] or clock["frame_s"])) if clock.get("frame_s") else None
        ctx.record(device=p.device, frames=n, success=bool(ok.all()), ms_per_frame=ms,
                   total_s=clock.get("total_s"), frame_s=clock.get("frame_s"))

