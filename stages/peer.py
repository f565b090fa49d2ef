"""Stage `peer`: the same body motion and garment through a peer simulator and our dense grid.

Three runs on the first ``frames`` frames of a capture motion, each scored against the capture's
tracked meshes with CD x 1e3 / F-score over the simulated frames 1..K-1, each with its per-frame
wall time:

* **Newton VBD** (``newton.solvers.SolverVBD`` through
  :func:`stages.capture.groundtruth_newton.simulate_ground_truth`) with Newton's
  ``DEFAULT_MATERIAL``. Not the capture's ground-truth material: that lives in the capture's
  private ``truth/groundtruth.json``, which no stage reads. The cloth starts from the tracked first
  frame of the motion, which is also its rest shape.
* **ours, dense grid**: our MPM solver with the fitted material in the reference's layout, a
  fixed cube around the whole scene (body over the motion + garment + margin), at the simulate
  task's dx and substeps.
* **ours, moving box**: the simulate task's own output (``simulate.json`` timing,
  ``garment.npz`` positions) for the same frames.

Writes ``peer.json`` (format in docs/report.md).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register
from pipeline.store import read_manifest

OUTPUT = "peer.json"


@dataclass(frozen=True)
class PeerParams:
    motion: str = field(default="test", metadata={"help": "the [[motion]] (a capture clip with ground truth)"})
    frames: int = field(default=3, metadata={"check": lambda v: None if v >= 2 else "must be >= 2",
                                             "help": "first K frames of the motion (K-1 simulated)"})
    device: str = field(default="cpu", metadata={"help": "'cpu' or 'cuda[:N]' for both simulators"})
    newton_substeps: int = field(default=20, metadata={"check": positive, "help": "VBD steps per frame"})
    newton_iterations: int = field(default=10, metadata={"check": positive, "help": "VBD iterations per step"})
    dense_margin: float = field(default=0.1, metadata={"help": "margin [m] of the dense cube around the scene"})
    samples: int = field(default=20_000, metadata={"check": positive, "help": "area-uniform samples per mesh"})
    seed: int = 0


def scene_cube(body_frames, garment_frames, margin: float):
    """The reference's fixed cube: a cube around every body and garment position, + margin."""
    import numpy as np

    pts = np.concatenate([np.asarray(body_frames).reshape(-1, 3), np.asarray(garment_frames).reshape(-1, 3)])
    lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    return tuple(float(v) for v in centre - half), tuple(float(v) for v in centre + half)


def median_after_first(frame_s) -> float:
    """Per-frame time [s]: the median over frames after the first (warm-up), or the one frame."""
    import numpy as np

    t = np.asarray(frame_s, dtype=np.float64)
    return float(np.median(t[1:] if len(t) > 1 else t)) if len(t) else float("nan")


@register
class Peer(Stage):
    name = "peer"
    version = 4
    Params = PeerParams
    outputs = (OUTPUT,)
    description = "Newton VBD (default material) and our dense-grid mode vs our moving box: time and CD"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "fit": StageOutput("fit_physics"),
                "simulate": StageOutput("simulate")}

    def run(self, ctx):
        import platform
        import time

        import numpy as np
        import warp as wp

        from solver.metrics import sequence_metrics
        from solver.mpm import SolverConfig, simulate_garment
        from stages.ingest import load_ingested
        from stages.motion import attachment_of, garment_rest, load_motion, source_kind
        from stages.simulate import material_from_fit, simulated_params

        wp.config.quiet = True
        p = ctx.params
        sim_dir = ctx.inputs.get(f"simulate[{p.motion}]")
        if sim_dir is None:
            raise StageError(f"[peer] motion {p.motion!r} is not one of the project's motions")
        prov = json.loads((sim_dir / "avatarbake.provenance.json").read_text())
        entry, sim_params = prov["motion"], simulated_params(sim_dir)
        if source_kind(entry["source"])[0] != "capture":
            raise StageError(f"[peer] motion {p.motion!r} has no ground truth (source {entry['source']!r})")
        sim_report = json.loads((sim_dir / "simulate.json").read_text())
        cap = load_ingested(ctx.input("ingest"))
        motion = load_motion(cap, entry, {}, sim_params["train_clip"], p.frames)
        k = len(motion.body_frames)
        if k < 2:
            raise StageError(f"[peer] motion {p.motion!r} has fewer than 2 frames")
        faces = cap["garment_faces"]
        tracked = motion.tracked.astype(np.float64)
        ids, tri, bary = attachment_of(cap)[:3]   # Newton keeps the offset it starts with

        def score(positions):
            m = sequence_metrics(np.asarray(positions, np.float64)[1:k], tracked[1:k], faces,
                                 n_samples=p.samples, seed=p.seed)
            return {"cd_x1e3": m["cd_x1e3"], "fscore": m["fscore"],
                    "per_frame_cd_x1e3": [float(v) for v in m["per_frame_cd_x1e3"]]}

        rows = []
        # --- Newton VBD, Newton's default material ---------------------------------------
        from stages.capture.groundtruth_newton import DEFAULT_MATERIAL, GroundTruthError, simulate_ground_truth

        ctx.progress(0, 3, "Newton VBD")
        stamps = []
        t0 = time.perf_counter()
        newton_row = {"name": "newton_vbd", "label": "Newton VBD (default material)",
                      "simulator": "newton.solvers.SolverVBD", "material": dict(DEFAULT_MATERIAL),
                      "material_source": "groundtruth_newton.DEFAULT_MATERIAL (not the capture's)",
                      "substeps": p.newton_substeps, "iterations": p.newton_iterations}
        try:
            gt = simulate_ground_truth(motion.body_frames, cap["body_faces"], motion.garment_start, faces,
                                       ids, tri, bary, motion.fps, material=None,
                                       substeps=p.newton_substeps, device=p.device,
                                       iterations=p.newton_iterations,
                                       progress=lambda done, total: stamps.append(time.perf_counter()))
            frame_s = list(np.diff(stamps)) if len(stamps) > 1 else []
            newton_row.update(score(gt.positions), ok=True, reason="",
                              s_per_frame=median_after_first(frame_s) if frame_s else gt.timings["per_frame_s"],
                              frame_s=[float(t) for t in frame_s], setup_s=float(gt.timings["setup_s"]),
                              solver={kk: v for kk, v in gt.solver.items() if kk in (
                                  "newton_version", "dt", "contact_gap_used", "speed_cap_m_per_s",
                                  "frames_near_speed_cap", "body_faces_simulated", "graph")})
        except (GroundTruthError, ImportError, ValueError) as exc:
            newton_row.update(ok=False, reason=f"{type(exc).__name__}: {exc}", s_per_frame=None,
                              cd_x1e3=None, fscore=None)
        newton_row["wall_s"] = time.perf_counter() - t0
        rows.append(newton_row)

        # --- ours, dense grid (reference layout) -----------------------------------------
        ctx.progress(1, 3, "ours, dense grid")
        material = material_from_fit(ctx.input("fit"))
        dx, substeps = float(sim_params["dx"]), int(sim_params["substeps"])
        lo, hi = scene_cube(motion.body_frames, np.concatenate([tracked, motion.garment_start[None]]),
                            p.dense_margin)
        dense = simulate_garment(garment_rest(cap, sim_params["train_clip"]), faces, attachment_of(cap),
                                 cap["body_faces"], motion.body_frames, motion.fps, [material], dx=dx,
                                 substeps=substeps, device=p.device, initial_vertices=motion.garment_start,
                                 resolve_initial_penetration=True, config=SolverConfig(dense_box=(lo, hi)))
        rows.append({"name": "ours_dense", "label": "ours, dense grid (reference layout)",
                     "simulator": "solver.mpm (SolverConfig.dense_box)", **score(dense.positions[0]),
                     "ok": bool(dense.ok[0].all()), "reason": "; ".join(r for r in dense.reasons[0] if r),
                     "s_per_frame": median_after_first(dense.timing["frame_s"]),
                     "frame_s": [float(t) for t in dense.timing["frame_s"]],
                     "dx": dx, "substeps": substeps, "substeps_taken": [int(s) for s in dense.substeps],
                     "grid_dims": dense.timing["grid_dims"], "grid_nodes": int(dense.timing["grid_nodes_per_instance"]),
                     "grid_bytes": int(dense.timing["grid_bytes"]), "box": [list(lo), list(hi)]})

        # --- ours, moving box: the simulate task's output --------------------------------
        ctx.progress(2, 3, "ours, moving box (simulate output)")
        with np.load(sim_dir / "garment.npz", allow_pickle=False) as data:
            positions = data["positions"][:k]
        if len(positions) < k:
            raise StageError(f"[peer] simulate[{p.motion}] has {len(positions)} frames, fewer than frames = {k}")
        timing = sim_report.get("solver", {})
        sim_manifest = read_manifest(sim_dir) or {}
        frame_s = (sim_manifest.get("info", {}).get("frame_s") or [])[:k - 1]
        rows.append({"name": "ours_moving_box", "label": "ours, moving box (simulate stage)",
                     "simulator": "solver.mpm (default)", **score(positions),
                     "ok": bool(sim_report.get("success", True)), "reason": "",
                     "s_per_frame": median_after_first(frame_s), "frame_s": [float(t) for t in frame_s],
                     "dx": float(sim_report.get("dx", dx)), "substeps": int(sim_report.get("substeps_requested", substeps)),
                     "substeps_taken": sim_report.get("substeps_taken", [])[:k - 1],
                     "grid_dims": timing.get("grid_dims"), "grid_nodes": timing.get("grid_nodes_per_instance"),
                     "grid_bytes": timing.get("grid_bytes"), "device": sim_report.get("device"),
                     "timing_source": f"simulate[{p.motion}]/avatarbake.provenance.json (its own run)"})
        out = {"motion": p.motion, "source": entry["source"], "frames": k, "frame_start": int(motion.frame_start),
               "fps": float(motion.fps), "device": p.device, "host": platform.node(), "samples": p.samples,
               "metric_frames": "simulated frames 1..K-1 against the capture's tracked meshes",
               "time": "median wall time of one simulated frame (1/fps s) after the first, device synchronised",
               "garment_vertices": int(motion.garment_start.shape[0]), "rows": rows}
        (ctx.out / OUTPUT).write_text(json.dumps(out, indent=2, default=float))
        ctx.record(device=p.device, **{f"{r['name']}_s_per_frame": r["s_per_frame"] for r in rows})
