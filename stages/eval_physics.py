"""Stage `eval_physics`: geometry accuracy on a held-out motion, beside the method's ablations.

For the test motion (a capture clip whose ground truth came from the independent simulator) it
compares, per frame, the simulated garment against the tracked one with CD x 1e3, F-score
(DESIGN.md's definitions) and edge strain, for (a) the fitted parameters (the simulate stage's
output), (b) default parameters (the paper's "- Physics"), (c) the isotropic model
("- Anisotropy"), and (d) the oracle: a sweep of E on the test motion itself, every other
parameter as fitted, whose best says how far the fitted E is from the one that would have
predicted this motion best. Every run starts as the simulate stage did (tracked velocity or rest).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register


@dataclass(frozen=True)
class EvalPhysicsParams:
    motion: str = field(default="test", metadata={"help": "the [[motion]] to evaluate (source capture:<clip>)"})
    samples: int = field(default=100_000, metadata={"check": positive, "help": "area-uniform samples per mesh"})
    seed: int = 0
    oracle_decades: list[float] = field(default_factory=lambda: [-1.0, -0.5, -0.25, 0.0, 0.25, 0.5, 1.0], metadata={
        "help": "the oracle: the test motion simulated with E = fitted E x 10^d for each d (other parameters as "
                "fitted; d = 0 is the fitted run), each as the simulate stage would; empty = no oracle"})
    oracle_refine: bool = field(default=True, metadata={
        "help": "a second batch at +-0.1 decade around the sweep's best, in steps of 0.025 (so the best E is "
                "known to 6 %)"})


@register
class EvalPhysics(Stage):
    name = "eval_physics"
    version = 7
    Params = EvalPhysicsParams
    outputs = ("eval_physics.json",)
    description = "CD x 1e3 / F-score / edge strain on the test motion: fitted vs default vs isotropic vs an E sweep"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "fit": StageOutput("fit_physics"),
                "simulate": StageOutput("simulate")}

    def run(self, ctx):
        import numpy as np

        from solver.metrics import SequenceScorer, edge_strain, free_edges
        from solver.mpm import GarmentMaterial, simulate_garment
        from stages.ingest import load_ingested
        from stages.motion import attachment_of, garment_rest, load_motion, source_kind
        from stages.simulate import material_from_fit, simulated_params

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
        sim_params = simulated_params(sim_dir)
        cap = load_ingested(ctx.input("ingest"))
        motion = load_motion(cap, entry, {}, sim_params["train_clip"], sim_params["max_frames"])
        faces = cap["garment_faces"]
        rest = garment_rest(cap, sim_params["train_clip"])
        edges = free_edges(faces, cap["attach_vertex_ids"])
        with np.load(sim_dir / "garment.npz", allow_pickle=False) as data:
            fitted_frames = data["positions"].astype(np.float64)
        fitted = material_from_fit(ctx.input("fit"))
        start_velocity = motion.start_velocity(sim_params.get("start_velocity", False))

        def simulate(materials):
            return simulate_garment(rest, faces, attachment_of(cap), cap["body_faces"], motion.body_frames,
                                    motion.fps, materials, dx=sim_params["dx"], substeps=sim_params["substeps"],
                                    device=sim_params["device"], initial_vertices=motion.garment_start,
                                    initial_velocities=start_velocity, resolve_initial_penetration=True)

        score = SequenceScorer(motion.tracked, faces, n_samples=p.samples, seed=p.seed)

        def scored(pred, success, material):
            m = score(pred, faces)
            strain = edge_strain(pred, rest, edges)
            return {"youngs_modulus": material.youngs_modulus, "rest_shape_alpha": material.rest_shape_alpha,
                    "cd_x1e3": m["cd_x1e3"], "fscore": m["fscore"], "success": bool(success),
                    "p99_edge_strain": float(max(strain["p99"])), "max_edge_strain": float(max(strain["max"])),
                    "per_frame_cd_x1e3": [float(v) for v in m["per_frame_cd_x1e3"]],
                    "per_frame_fscore": [float(v) for v in m["per_frame_fscore"]],
                    "per_frame_p99_edge_strain": [float(v) for v in strain["p99"]]}

        steps = 3 + (1 if p.oracle_decades else 0) + (1 if p.oracle_decades and p.oracle_refine else 0)
        results = {"fitted": scored(fitted_frames, motion_entry["success"], fitted)}
        for i, (label, material) in enumerate({"default": GarmentMaterial(),
                                               "isotropic": fitted.replace(isotropic=True)}.items()):
            ctx.progress(i + 1, steps, f"simulating {label}")
            sim = simulate([material])
            results[label] = scored(sim.positions[0].astype(np.float64), sim.ok[0].all(), material)
        oracle = None
        if p.oracle_decades:
            ctx.progress(3, steps, f"oracle: {len(p.oracle_decades)} values of E")
            decades = [float(d) for d in p.oracle_decades]
            # the fitted E belongs to the sweep: its run from the simulate stage, unless asked for again
            sweep = ([] if 0.0 in decades else [results["fitted"]]) + self._sweep(simulate, scored, fitted, decades)
            if p.oracle_refine:
                ctx.progress(4, steps, "oracle: refining around the best E")
                best = min(sweep, key=lambda r: r["cd_x1e3"])
                centre = math.log10(best["youngs_modulus"] / fitted.youngs_modulus)
                fine = [centre + d for d in (-0.1, -0.075, -0.05, -0.025, 0.025, 0.05, 0.075, 0.1)
                        if abs(centre + d) > 1e-9]
                sweep = sweep + self._sweep(simulate, scored, fitted, fine)
            sweep = sorted(sweep, key=lambda r: r["youngs_modulus"])
            best = min(sweep, key=lambda r: r["cd_x1e3"])
            oracle = {"sweep": [{k: r[k] for k in ("youngs_modulus", "cd_x1e3", "fscore", "success",
                                                   "p99_edge_strain", "max_edge_strain")} for r in sweep],
                      "best": best, "rest_shape_alpha": fitted.rest_shape_alpha,
                      "note": "the test motion simulated over a sweep of E with every other parameter as fitted: "
                              "the best E is what a fit on this motion itself would aim at"}
        out = {"fitted": results["fitted"], "default": results["default"], "isotropic": results["isotropic"],
               "oracle": oracle,
               "success": {k: results[k]["success"] for k in ("fitted", "default", "isotropic")},
               "motion": p.motion, "frames": int(len(fitted_frames)), "samples": p.samples,
               "settings": {"dx": sim_params["dx"], "substeps": sim_params["substeps"], "device": sim_params["device"],
                            "start": "tracked velocity" if start_velocity is not None else "rest",
                            "samples": p.samples, "frames": int(len(fitted_frames))},
               "ground_truth": "capture tracked meshes (independent simulator)",
               "order_holds": results["fitted"]["cd_x1e3"] < results["default"]["cd_x1e3"]
               < results["isotropic"]["cd_x1e3"],
               "checks": _checks(results, oracle)}
        (ctx.out / "eval_physics.json").write_text(json.dumps(out, indent=2))
        ctx.record(**{f"cd_{k}": results[k]["cd_x1e3"] for k in ("fitted", "default", "isotropic")},
                   **({"cd_oracle": oracle["best"]["cd_x1e3"]} if oracle else {}))

    @staticmethod
    def _sweep(simulate, scored, fitted, decades):
        """One simulation per E, each alone: a batch would take the substeps of its stiffest member
        (the elastic bound), and the solver's numerical damping depends on the substeps, so its
        members would not be simulated as the simulate stage simulates that E."""
        import numpy as np

        rows = []
        for d in decades:
            material = fitted.replace(youngs_modulus=fitted.youngs_modulus * 10.0 ** d)
            sim = simulate([material])
            rows.append(scored(sim.positions[0].astype(np.float64), sim.ok[0].all(), material))
        return rows


def _checks(results, oracle) -> dict:
    """The transfer bar, as facts of this evaluation (each true or false, never asserted here)."""
    fitted, default, iso = (results[k]["cd_x1e3"] for k in ("fitted", "default", "isotropic"))
    checks = {
        "fitted_not_worse_than_default": fitted <= default,
        "fitted_vs_default_cd_reduction": 1.0 - fitted / default if default > 0 else None,
        "isotropic_over_fitted_cd": iso / fitted if fitted > 0 else None,
        "fitted_p99_edge_strain_at_most_10pct": results["fitted"]["p99_edge_strain"] <= 0.10,
        "every_frame_succeeds": bool(results["fitted"]["success"]),
    }
    if oracle:
        best_e = oracle["best"]["youngs_modulus"]
        checks["fitted_e_over_oracle_e"] = results["fitted"]["youngs_modulus"] / best_e
        checks["fitted_e_within_10pct_of_oracle"] = abs(results["fitted"]["youngs_modulus"] / best_e - 1.0) <= 0.10
        checks["fitted_cd_over_oracle_cd"] = fitted / oracle["best"]["cd_x1e3"] if oracle["best"]["cd_x1e3"] > 0 else None
    return checks
