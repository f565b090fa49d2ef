"""Stage `fit_physics`: fit the garment's physics to the tracked meshes of the training window.

What is identifiable: with gravity and velocity-projecting colliders, scaling every stiffness
(E, gamma, kappa) and the density by one factor leaves the motion unchanged, so only the
stiffness-to-density ratios can be learnt. We fix the density rho and the reference's gamma,
kappa (as the method does) and fit theta = (log10 E, alpha): log10 E stands for E/rho at the
fixed rho. The report shows this with the finite-difference Jacobian's singular values in
(log E, log rho, log gamma=kappa): the last one is ~0 along the common-scale direction.

Optimiser: Levenberg–Marquardt on the per-vertex residual (solver/fit.py); each iteration is
two batched launches (the point and its finite-difference neighbours; three damped trials).

What it sees: a window of the training clip where the body moves most (`window = "motion"`;
it warns when the window carries no motion), started from the window's first tracked frame
moving with the velocity its first tracked frames show (`start_velocity`), against the rest shape
of the clip's first frame. The fit holds at its own dx and time step (the solver's numerical
damping depends on both): `simulate` takes its substeps by default and warns where it differs
(docs/physics-transfer.md).
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register

PHYSICS_JSON = "physics.json"


@dataclass(frozen=True)
class FitPhysicsParams:
    train_clip: str = "train"
    frames: int = field(default=25, metadata={"check": positive, "help": "training window length in frames (the reference: 25)"})
    iterations: int = field(default=30, metadata={"check": positive, "help": "Levenberg-Marquardt iterations at most"})
    dx: float = field(default=0.02, metadata={"check": positive, "help": "grid spacing [m] of the fitting simulations"})
    substeps: int = field(default=100, metadata={"check": positive})
    device: str = "cpu"
    fit_alpha: bool = field(default=True, metadata={"help": "also fit the rest-shape scale alpha"})
    sensitivity: bool = field(default=True, metadata={"help": "report the Jacobian in (log E, log rho, log gamma=kappa)"})
    window: str = field(default="motion", metadata={
        "choices": ("motion", "start"),
        "help": "where the training window sits in the clip: 'motion', where the body moves most (the most "
                "kinetic energy); 'start', the clip's first frames"})
    start_velocity: bool = field(default=True, metadata={"help": "start each fitting simulation with the velocity of the "
                                                                 "window's first tracked frames; off: at rest"})


@register
class FitPhysics(Stage):
    name = "fit_physics"
    version = 7
    Params = FitPhysicsParams
    outputs = ("physics.usda", PHYSICS_JSON, "fit.json")
    description = "fit E (E/rho) and the rest-shape scale alpha to the tracked garment (LM, batched)"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "garment": StageOutput("garment")}

    def run(self, ctx):

        import usd_io
        from solver.fit import fit_garment_physics
        from solver.mpm import GarmentMaterial, simulate_garment
        from stages.garment import material_to_physics
        from stages.ingest import load_ingested
        from stages.motion import attachment_of

        p = ctx.params
        cap = load_ingested(ctx.input("ingest"))
        clip = cap.clip_slice(p.train_clip)
        if clip.stop - clip.start < 3:
            raise StageError(f"training clip {p.train_clip!r} has fewer than 3 frames")
        local = cap.get("rig_local_transforms")
        if local is not None:
            from stages.motion import pose_body
            clip_body = pose_body(cap, local[clip])
        else:
            clip_body = cap["body_frames"][clip]
        from solver.fit import choose_window, tracked_start_velocity, window_motion
        from stages.motion import garment_rest, resolved

        first = choose_window(clip_body, p.frames, p.window)
        window = slice(clip.start + first, clip.start + first + min(p.frames, clip.stop - clip.start))
        body = clip_body[first:first + (window.stop - window.start)]
        tracked = cap["garment_frames"][window]
        motion = window_motion(body)
        if motion["max_displacement_m"] < 0.01:
            print(f"warning: [fit_physics] the training window (frames {window.start}..{window.stop - 1} of clip "
                  f"{p.train_clip!r}) carries almost no motion: no body vertex moves more than "
                  f"{motion['max_displacement_m'] * 100:.2f} cm, so the fit sees only the garment settling. "
                  f"Use a longer window ([fit_physics] frames) or a clip that moves", file=sys.stderr)
        # the rest shape is the garment's (the clip's first frame, as the simulate stage uses it);
        # the start state is the window's first frame, moving as the tracked frames show
        rest = garment_rest(cap, p.train_clip)
        start = resolved(cap, tracked[0], body[0])
        start_velocity = tracked_start_velocity(tracked, cap.fps) if p.start_velocity else None
        from solver.mpm.resolution import resolution_warning

        coarse = resolution_warning(rest, cap["garment_faces"], p.dx)
        if coarse:
            print(f"warning: [fit_physics] {coarse}", file=sys.stderr)
        base = GarmentMaterial()
        args = (rest, cap["garment_faces"], attachment_of(cap), cap["body_faces"], body, cap.fps)

        def simulate(materials):
            return simulate_garment(*args, materials, dx=p.dx, substeps=p.substeps, device=p.device,
                                    initial_vertices=start, initial_velocities=start_velocity,
                                    resolve_initial_penetration=True)

        ctx.progress(0, p.iterations, "scanning E (one batch, more where the best is at an end)")
        try:
            result = fit_garment_physics(
                *args, tracked, base, dx=p.dx, substeps=p.substeps, device=p.device,
                iterations=p.iterations, fit_alpha=p.fit_alpha, initial_vertices=start,
                initial_velocities=start_velocity,
                progress=lambda i, n, c: ctx.progress(i, n, f"LM iteration {i}/{n}, rms {math.sqrt(2 * c) * 1000:.2f} mm"))
        except FloatingPointError as exc:
            raise StageError(f"physics fit: {exc}") from None
        fit, fitted, theta0 = result.fit, result.material, result.initial_theta
        initial_rms = math.sqrt(2 * fit.history[0]["cost"]) if fit.history else None
        record = {
            "resolution_warning": coarse,
            "parametrisation": result.parametrisation,
            "theta": fit.theta.tolist(), "initial_theta": list(theta0),
            "youngs_modulus": fitted.youngs_modulus, "rest_shape_alpha": fitted.rest_shape_alpha,
            "fixed": {"density": base.density, "shear_stiffness": base.shear_stiffness,
                      "normal_stiffness": base.normal_stiffness, "poissons_ratio": base.poissons_ratio},
            "identifiable": ["youngs_modulus/density"] + (["rest_shape_alpha"] if p.fit_alpha else []),
            "rms_m": math.sqrt(2 * fit.cost), "initial_rms_m": initial_rms,
            "loss_curve": [h["cost"] for h in fit.history] + [fit.cost],
            "iterations": fit.iterations, "simulations": fit.evaluations, "batches": fit.batches,
            "converged": fit.converged, "device": p.device,
            "jacobian_singular_values": fit.jacobian_singular_values.tolist(),
            "window": {"clip": p.train_clip, "frames": int(window.stop - window.start), "choice": p.window,
                       "first_frame": int(cap["frame_range"][0]) + window.start, **motion},
            "start": "tracked velocity" if start_velocity is not None else "rest",
            "dx": p.dx, "substeps_requested": p.substeps, "substeps_used": result.substeps,
            "scan": [{"log10_youngs_modulus": e, "cost": c} for e, c in result.scan],
            "history": fit.history,
        }
        if p.sensitivity:
            record["sensitivity"] = _sensitivity(simulate, tracked, fitted)
            record["simulations"] += 4
        physics = material_to_physics(fitted)
        usd_io.write_physics_overlay(ctx.out / "physics.usda", physics=physics, fps=cap.fps,
                                     provenance=ctx.provenance, body_friction=fitted.body_friction)
        (ctx.out / PHYSICS_JSON).write_text(json.dumps({"physics": physics, "body_friction": fitted.body_friction},
                                                       indent=2))
        (ctx.out / "fit.json").write_text(json.dumps(record, indent=2))
        ctx.record(device=p.device, iterations=fit.iterations, simulations=record["simulations"],
                   rms_mm=record["rms_m"] * 1000, fit_wall_s=fit.wall_s)


def _sensitivity(simulate, tracked, material):
    """Singular values of d(positions)/d(log E, log rho, log gamma=kappa) at the fit: one batch."""
    import numpy as np

    h = 0.05
    f = 10.0 ** h
    probes = [material,
              material.replace(youngs_modulus=material.youngs_modulus * f),
              material.replace(density=material.density * f),
              material.replace(shear_stiffness=material.shear_stiffness * f,
                               normal_stiffness=material.normal_stiffness * f)]
    pos = simulate(probes).positions[:, 1:].astype(np.float64)
    jac = np.stack([(pos[i] - pos[0]).ravel() / h for i in (1, 2, 3)], axis=1) / math.sqrt(pos[0].size)
    u, s, vt = np.linalg.svd(jac, full_matrices=False)
    return {"parameters": ["log10_youngs_modulus", "log10_density", "log10_shear_and_normal_stiffness"],
            "singular_values_m_per_decade": s.tolist(),
            "weakest_direction": vt[-1].tolist(),
            "note": "singular values of d(positions)/d(parameters) [m per decade] and the least "
                    "sensitive direction; scaling E, rho, gamma, kappa together leaves the motion "
                    "unchanged exactly (tests/fitting/test_fit.py), so only ratios are fitted"}
