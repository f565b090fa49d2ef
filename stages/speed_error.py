"""Stage `speed_error`: per-frame simulation time against error over a (dx, substeps) grid.

Runs our MPM solver (the fitted material, as the simulate stage does) on the first ``frames``
frames of the test clip for every (dx, substeps) pair of the grid and records, per setting, the
per-frame wall time (device synchronised, after a warm-up run, median over the simulated frames)
and CD x 1e3 / F-score over the simulated frames 1..K-1 against (a) the finest setting of the
grid (smallest dx, most substeps) and (b) the capture's tracked meshes (the ground truth).
The project's default setting (the ``[simulate]`` dx and substeps, read from the simulate task's
provenance, or ``default_dx`` / ``default_substeps``) is run too when it is not on the grid and
is marked ``"default": true``. Writes ``speed_error.json`` (format in docs/report.md).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register

OUTPUT = "speed_error.json"


@dataclass(frozen=True)
class SpeedErrorParams:
    motion: str = field(default="test", metadata={"help": "the [[motion]] (a capture clip with ground truth)"})
    frames: int = field(default=3, metadata={"check": lambda v: None if v >= 2 else "must be >= 2",
                                             "help": "first K frames of the motion (K-1 simulated)"})
    dxs: list[float] = field(default_factory=lambda: [0.16, 0.08],
                             metadata={"help": "grid spacings [m] of the grid (the default setting is added)"})
    substeps: list[int] = field(default_factory=lambda: [20, 200],
                                metadata={"help": "substeps per frame requested (the CFL bound may raise them)"})
    default_dx: float = field(default=0.0, metadata={"help": "the default setting's dx [m]; 0: the simulate task's"})
    default_substeps: int = field(default=0, metadata={"help": "the default setting's substeps; 0: the simulate task's"})
    samples: int = field(default=20_000, metadata={"check": positive, "help": "area-uniform samples per mesh"})
    seed: int = 0
    device: str = field(default="cpu", metadata={"help": "'cpu' or 'cuda[:N]'"})
    train_clip: str = field(default="", metadata={"help": "clip of the garment's rest shape; '': the simulate task's (else 'train')"})


def simulate_provenance(inputs: dict, motion: str) -> dict | None:
    """The provenance of ``simulate[motion]`` among a task's inputs, or None."""
    folder = inputs.get(f"simulate[{motion}]")
    if folder is None or not (folder / "avatarbake.provenance.json").exists():
        return None
    return json.loads((folder / "avatarbake.provenance.json").read_text())


def frame_time(frame_s) -> float:
    """Per-frame time [s] of a run: the median of its frames (after the stage's warm-up run)."""
    import numpy as np

    return float(np.median(np.asarray(frame_s, dtype=np.float64))) if len(frame_s) else float("nan")


@register
class SpeedError(Stage):
    name = "speed_error"
    version = 4
    Params = SpeedErrorParams
    outputs = (OUTPUT,)
    description = "per-frame time vs CD x 1e3 over a (dx, substeps) grid, default marked"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "fit": StageOutput("fit_physics"),
                "simulate": StageOutput("simulate", optional=True)}

    def run(self, ctx):
        import platform

        import numpy as np
        import warp as wp

        from solver.metrics import sequence_metrics
        from solver.mpm import simulate_garment
        from stages.ingest import load_ingested
        from stages.motion import attachment_of, garment_rest, load_motion, source_kind
        from stages.simulate import material_from_fit, simulated_params

        wp.config.quiet = True
        p = ctx.params
        if not p.dxs or not p.substeps:
            raise StageError("[speed_error] dxs and substeps must not be empty")
        prov = simulate_provenance(ctx.inputs, p.motion)
        sim_params = simulated_params(ctx.inputs[f"simulate[{p.motion}]"]) if prov else {}
        entry = (prov or {}).get("motion") or {"name": p.motion, "source": f"capture:{p.motion}"}
        if source_kind(entry["source"])[0] != "capture":
            raise StageError(f"[speed_error] motion {p.motion!r} has no ground truth (source {entry['source']!r})")
        default_dx = p.default_dx or sim_params.get("dx")
        default_sub = p.default_substeps or sim_params.get("substeps")
        if not default_dx or not default_sub:
            raise StageError("[speed_error] no default setting: the project has no simulate task for motion "
                             f"{p.motion!r}; set [speed_error] default_dx and default_substeps")
        default_source = ("params" if p.default_dx and p.default_substeps
                          else f"simulate[{p.motion}] provenance")
        train_clip = p.train_clip or sim_params.get("train_clip", "train")

        cap = load_ingested(ctx.input("ingest"))
        motion = load_motion(cap, entry, {}, train_clip, p.frames)
        if len(motion.body_frames) < 2:
            raise StageError(f"[speed_error] motion {p.motion!r} has fewer than 2 frames")
        faces = cap["garment_faces"]
        material = material_from_fit(ctx.input("fit"))
        rest = garment_rest(cap, train_clip)

        grid = [(float(dx), int(n)) for dx in p.dxs for n in p.substeps]
        default = (float(default_dx), int(default_sub))
        if default not in grid:
            grid.append(default)
        grid = sorted(set(grid), key=lambda s: (-s[0], s[1]))     # coarse/cheap first
        finest = min(grid, key=lambda s: (s[0], -s[1]))

        def run_one(dx, substeps, frames):
            return simulate_garment(rest, faces, attachment_of(cap), cap["body_faces"], frames, motion.fps,
                                    [material], dx=dx, substeps=substeps, device=p.device,
                                    initial_vertices=motion.garment_start, resolve_initial_penetration=True)

        # Warm-up: loads/compiles every kernel once so no setting pays for it.
        ctx.progress(0, len(grid) + 1, "warm-up")
        run_one(max(s[0] for s in grid), min(s[1] for s in grid), motion.body_frames[:2])
        runs = {}
        for i, (dx, n) in enumerate(grid):
            ctx.progress(i + 1, len(grid) + 1, f"dx={dx} substeps={n}")
            runs[(dx, n)] = run_one(dx, n, motion.body_frames)
        ref = runs[finest].positions[0].astype(np.float64)
        tracked = motion.tracked.astype(np.float64)
        settings = []
        for (dx, n), res in runs.items():
            pos = res.positions[0].astype(np.float64)
            vs_gt = sequence_metrics(pos[1:], tracked[1:], faces, n_samples=p.samples, seed=p.seed)
            vs_fine = (sequence_metrics(pos[1:], ref[1:], faces, n_samples=p.samples, seed=p.seed)
                       if (dx, n) != finest else None)
            settings.append({
                "dx": dx, "substeps": n, "substeps_taken": [int(s) for s in res.substeps],
                "s_per_frame": frame_time(res.timing["frame_s"]),
                "frame_s": [float(t) for t in res.timing["frame_s"]],
                "cd_x1e3_vs_gt": vs_gt["cd_x1e3"], "fscore_vs_gt": vs_gt["fscore"],
                "cd_x1e3_vs_finest": vs_fine["cd_x1e3"] if vs_fine else 0.0,
                "fscore_vs_finest": vs_fine["fscore"] if vs_fine else 100.0,
                "success": bool(res.ok[0].all()),
                "reasons": [r for r in res.reasons[0] if r],
                "grid_nodes": int(res.timing["grid_nodes_per_instance"]),
                "default": (dx, n) == default, "finest": (dx, n) == finest,
            })
        out = {
            "motion": p.motion, "source": entry["source"], "frames": int(len(motion.body_frames)),
            "frame_start": int(motion.frame_start), "fps": float(motion.fps),
            "metric_frames": "simulated frames 1..K-1 (frame 0 is the shared start state)",
            "device": p.device, "host": platform.node(), "samples": p.samples,
            "garment_vertices": int(rest.shape[0]),
            "default": {"dx": default[0], "substeps": default[1], "from": default_source},
            "finest": {"dx": finest[0], "substeps": finest[1]},
            "time": "median wall time of one simulated frame (1/fps s), device synchronised, after a warm-up run",
            "settings": settings,
        }
        (ctx.out / OUTPUT).write_text(json.dumps(out, indent=2))
        d = next(s for s in settings if s["default"])
        ctx.record(device=p.device, settings=len(settings), default_s_per_frame=d["s_per_frame"],
                   default_cd_x1e3=d["cd_x1e3_vs_gt"])
