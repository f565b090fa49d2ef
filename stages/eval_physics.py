"""Stage `eval_physics`: geometry accuracy on a held-out motion, beside the method's ablations.

For the test motion (a capture clip whose ground truth came from the independent simulator) it
compares, per frame, the simulated garment against the tracked one with CD x 1e3 and F-score
(DESIGN.md's definitions), for (a) the fitted parameters (the simulate stage's output),
(b) default parameters (the paper's "- Physics"), (c) the isotropic model ("- Anisotropy").
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register


@dataclass(frozen=True)
class EvalPhysicsParams:
    motion: str = field(default="test", metadata={"help": "the [[motion]] to evaluate (source capture:<clip>)"})
    samples: int = field(default=100_000, metadata={"check": positive, "help": "area-uniform samples per mesh"})
    seed: int = 0


@register
class EvalPhysics(Stage):
    name = "eval_physics"
    version = 4
    Params = EvalPhysicsParams
    outputs = ("eval_physics.json",)
    description = "CD x 1e3 / F-score on the test motion: fitted vs default vs isotropic"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "fit": StageOutput("fit_physics"),
                "simulate": StageOutput("simulate")}

    def run(self, ctx):
        import numpy as np

        from solver.metrics import sequence_metrics
        from solver.mpm import simulate_garment
        from stages.ingest import load_ingested
        from stages.motion import attachment_of, garment_rest, load_motion, source_kind
        from stages.simulate import material_from_fit

        p = ctx.params
        sim_dir = ctx.inputs.get(f"simulate[{p.motion}]")
        if sim_dir is None:
            raise StageError(f"[eval_physics] motion {p.motion!r} is not one of the project's motions")
        motion_entry = json.loads((sim_dir / "simulate.json").read_text())
        with open(sim_dir / "avatarbake.provenance.json") as fh:
            provenance = json.load(fh)
        entry = provenance["motion"]
        if source_kind(entry["source"])[0] != "capture":
            raise StageError(f"motion {p.motion!r} has no ground truth (source {entry['source']!r})")
        sim_params = provenance["params"]
        cap = load_ingested(ctx.input("ingest"))
        motion = load_motion(cap, entry, {}, sim_params["train_clip"], sim_params["max_frames"])
        faces = cap["garment_faces"]
        with np.load(sim_dir / "garment.npz", allow_pickle=False) as data:
            fitted_frames = data["positions"].astype(np.float64)
        fitted = material_from_fit(ctx.input("fit"))
        from solver.mpm import GarmentMaterial

        default = GarmentMaterial()
        isotropic = fitted.replace(isotropic=True)
        results = {}
        runs = {"default": default, "isotropic": isotropic}
        frames = {"fitted": fitted_frames}
        for i, (label, material) in enumerate(runs.items()):
            ctx.progress(i, len(runs) + 1, f"simulating {label}")
            sim = simulate_garment(garment_rest(cap, sim_params["train_clip"]), faces, attachment_of(cap),
                                   cap["body_faces"], motion.body_frames, motion.fps, [material],
                                   dx=sim_params["dx"], substeps=sim_params["substeps"],
                                   device=sim_params["device"], initial_vertices=motion.garment_start,
                                   resolve_initial_penetration=True)
            frames[label] = sim.positions[0].astype(np.float64)
            results.setdefault("success", {})[label] = bool(sim.ok[0].all())
        results["success"]["fitted"] = motion_entry["success"]
        for label, pred in frames.items():
            ctx.progress(len(runs), len(runs) + 1, f"metrics {label}")
            m = sequence_metrics(pred, motion.tracked, faces, n_samples=p.samples, seed=p.seed)
            results[label] = {"cd_x1e3": m["cd_x1e3"], "fscore": m["fscore"],
                              "per_frame_cd_x1e3": [float(v) for v in m["per_frame_cd_x1e3"]],
                              "per_frame_fscore": [float(v) for v in m["per_frame_fscore"]]}
        out = {"fitted": results["fitted"], "default": results["default"], "isotropic": results["isotropic"],
               "success": results["success"], "motion": p.motion, "frames": int(len(fitted_frames)),
               "samples": p.samples, "ground_truth": "capture tracked meshes (independent simulator)",
               "order_holds": results["fitted"]["cd_x1e3"] < results["default"]["cd_x1e3"]
               < results["isotropic"]["cd_x1e3"]}
        (ctx.out / "eval_physics.json").write_text(json.dumps(out, indent=2))
        ctx.record(**{f"cd_{k}": results[k]["cd_x1e3"] for k in ("fitted", "default", "isotropic")})
