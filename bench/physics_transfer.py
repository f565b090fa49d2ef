"""Does the fitted material predict a motion it was not fitted on? The experiments behind it.

Runs on the GPU machine with Warp, numpy, scipy and (for `truth`) Newton; no USD, no engine.
Every result goes to one JSON file per experiment under --out, with the settings and the
revision. Each experiment states its prediction in the JSON before the numbers.

  truth   Newton VBD ground truth of the demo capture regenerated at 1x, 2x and 4x the
          generator's substeps and iterations: CD x 1e3 between settings, edge strain of each;
          and the two generated captures (5x stiffer / 5x softer cloth, other motion pairs),
          saved as NPZ for `fit --case`.
  fit     at production settings (dx = garment extent / 100, 400 substeps, 25-frame window):
          fit E and alpha on the training clip, then the test clip with fitted / default /
          isotropic parameters and a sweep of E (the oracle), for each start-state variant.

  python3 bench/physics_transfer.py truth --out DIR [--device cuda:0]
  python3 bench/physics_transfer.py fit --out DIR [--case demo|DIR/case-stiff.npz ...] [--dx ...]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.benchmeta import git_rev, machine  # noqa: E402
from solver.metrics import edge_strain, free_edges  # noqa: E402
from stages.motion import PENETRATION_OFFSET_M  # noqa: E402

DEMO_CAPTURE = ROOT / "examples" / "demo" / "capture"
# The two extra captures of the bar: cloth 5x stiffer and 5x softer than the demo's truth, each
# with a train/test motion pair unlike the demo's walk/spin. `truth` also saves the demo's own
# scene at the generated captures' settings as case "demo4".
GENERATED = {
    "stiff": {"stiffness_factor": 5.0, "train": "jump", "test": "fast_spin"},
    "soft": {"stiffness_factor": 0.2, "train": "arm_raise", "test": "walk"},
}


@dataclass
class Case:
    name: str
    fps: float
    faces: np.ndarray
    body_faces: np.ndarray
    attachment: tuple          # (ids, body tris, barycentric, normal offset)
    body: np.ndarray           # (N, Vb, 3) posed body, every frame of the capture
    tracked: np.ndarray        # (N, V, 3) truth garment
    clips: dict                # name -> slice into the frame arrays
    truth: dict                # how the truth was made (never read by a fit)


def demo_case() -> Case:
    from stages.capture.format import load_capture

    cap = load_capture(DEMO_CAPTURE)
    a = cap.attachment
    clips = {c.name: slice(c.start - cap.frame_start, c.end - cap.frame_start + 1) for c in cap.clips}
    truth = json.loads((DEMO_CAPTURE / "truth" / "groundtruth.json").read_text())
    return Case("demo", cap.fps, cap.garment_faces, cap.body_faces,
                (a.vertex_ids, a.body_faces, a.barycentric, a.normal_offset),
                cap.body_vertex_frames().astype(np.float64), cap.garment_frames.astype(np.float64), clips,
                {"committed": truth["params"]})


def demo_generator_params() -> dict:
    return json.loads((DEMO_CAPTURE / "truth" / "groundtruth.json").read_text())["params"]


def generator_scene(params: dict, motions: tuple | None = None):
    """The generator's scene (body, garment, clips) for its recorded parameters."""
    from stages.capture import make_scene

    motions = motions or (params["train_motion"], params["test_motion"])
    return make_scene(garment=params["garment"], clips=(("train", motions[0]), ("test", motions[1])),
                      frames_per_clip=params["frames_per_clip"], fps=params["fps"], variant=params["variant"],
                      garment_resolution=params["garment_resolution"])


def generate_truth(params: dict, motions: tuple, stiffness_factor: float, substeps: int, iterations: int,
                   device: str):
    """The generator's garment dynamics (stages/synth.py, without the renders) at given settings."""
    from stages.capture.groundtruth_newton import simulate_ground_truth

    scene = generator_scene(params, motions)
    g, att = scene.garment, scene.garment.attachment
    stretch = params["stretch_stiffness"] * stiffness_factor
    material = {"stretch_stiffness": stretch, "area_stiffness": stretch, "density": params["density"]}
    frames = np.zeros((len(scene.body_frames), len(g.vertices), 3), np.float64)
    started = time.perf_counter()
    for clip in scene.clips:
        w = slice(clip.start, clip.end + 1)
        r = simulate_ground_truth(scene.body_frames[w], scene.body.faces, g.vertices, g.faces, att.vertex_ids,
                                  att.body_faces, att.barycentric, params["fps"], material=material,
                                  substeps=substeps, device=device, iterations=iterations,
                                  max_speed=params["newton_max_speed"], settle_frames=params["settle_frames"],
                                  seed=params["seed"])
        frames[w] = r.positions
    clips = {c.name: slice(c.start, c.end + 1) for c in scene.clips}
    info = {"material": material, "substeps": substeps, "iterations": iterations,
            "settle_frames": params["settle_frames"], "motions": list(motions),
            "wall_s": time.perf_counter() - started}
    return scene, frames, clips, info


def cd_sequence(a: np.ndarray, b: np.ndarray, faces, samples: int) -> dict:
    from solver.metrics import sequence_metrics

    m = sequence_metrics(a, b, faces, n_samples=samples, seed=0)
    return {"cd_x1e3": float(m["cd_x1e3"]), "fscore": float(m["fscore"]),
            "per_frame_cd_x1e3": [float(v) for v in m["per_frame_cd_x1e3"]]}


# ---------------------------------------------------------------------------------------------
# truth


def run_truth(args):
    params = demo_generator_params()
    if args.smoke:
        params.update(frames_per_clip=3, settle_frames=0, newton_substeps=3, newton_iterations=2)
    base_sub, base_it = params["newton_substeps"], params["newton_iterations"]
    demo = demo_case()
    out = {"experiment": "truth", "machine": machine(args.device), "git_rev": git_rev(), "samples": args.samples,
           "prediction": "the committed truth (30 substeps x 10 iterations) is not converged: its test clip moves "
                         "by CD x 1e3 0.3-1.0 against 4x settings (as large as the error we aim at) and its max "
                         "edge strain falls from ~15 % to under 5 % at 4x",
           "committed_settings": {"substeps": base_sub, "iterations": base_it}, "settings": []}
    runs = {}
    factors = (1, 2) if args.smoke else (1, 2, 4)
    for factor in factors:
        scene, frames, clips, info = generate_truth(params, (params["train_motion"], params["test_motion"]), 1.0,
                                                    base_sub * factor, base_it * factor, args.device)
        edges = free_edges(scene.garment.faces, scene.garment.attachment.vertex_ids)
        entry = {"factor": factor, **info,
                 "strain": {k: edge_strain(frames[s], scene.garment.vertices, edges) for k, s in clips.items()}}
        for k in clips:
            st = entry["strain"][k]
            entry["strain"][k] = {"p99_worst_frame": max(st["p99"]), "max_worst_frame": max(st["max"]),
                                  "per_frame": st}
        runs[factor] = frames
        if factor == args.generated_factor:
            save_case(Path(args.out) / f"case-demo{factor}.npz", params["fps"], scene, frames, clips, info)
        if factor == 1:
            entry["vs_committed_capture"] = {k: cd_sequence(frames[s], demo.tracked[demo.clips[k]][:len(frames[s])],
                                                            demo.faces, args.samples) for k, s in clips.items()}
        out["settings"].append(entry)
        print(f"truth x{factor}: {info['wall_s']:.1f} s, max strain "
              f"{ {k: round(v['max_worst_frame'], 4) for k, v in entry['strain'].items()} }", flush=True)
        write(args.out, "truth", out)
    out["between_settings"] = {f"x{a}_vs_x{b}": {k: cd_sequence(runs[a][s], runs[b][s], demo.faces, args.samples)
                                                 for k, s in clips.items()}
                               for a, b in ((1, 2), (2, 4), (1, 4)) if b in runs}
    write(args.out, "truth", out)
    for label, spec in GENERATED.items():
        sub, it = base_sub * args.generated_factor, base_it * args.generated_factor
        scene, frames, cl, info = generate_truth(params, (spec["train"], spec["test"]), spec["stiffness_factor"],
                                                 sub, it, args.device)
        save_case(Path(args.out) / f"case-{label}.npz", params["fps"], scene, frames, cl, info)
        att = scene.garment.attachment
        edges = free_edges(scene.garment.faces, att.vertex_ids)
        out.setdefault("generated", {})[label] = {
            **info, "max_strain": {k: float(max(edge_strain(frames[s], scene.garment.vertices, edges)["max"]))
                                   for k, s in cl.items()}}
        print(f"generated {label}: {info['wall_s']:.1f} s", flush=True)
        write(args.out, "truth", out)


def save_case(path: Path, fps, scene, frames, clips, info):
    att = scene.garment.attachment
    np.savez_compressed(path, fps=fps, faces=scene.garment.faces, body_faces=scene.body.faces,
                        attach_ids=att.vertex_ids, attach_faces=att.body_faces, attach_bary=att.barycentric,
                        attach_offset=att.normal_offset, body=scene.body_frames.astype(np.float32),
                        tracked=frames.astype(np.float32), train=np.array([clips["train"].start, clips["train"].stop]),
                        test=np.array([clips["test"].start, clips["test"].stop]), info=json.dumps(info))


def load_case(path: str) -> Case:
    if path == "demo":
        return demo_case()
    d = np.load(path, allow_pickle=False)
    att = (d["attach_ids"], d["attach_faces"], d["attach_bary"], d["attach_offset"])
    clips = {k: slice(int(d[k][0]), int(d[k][1])) for k in ("train", "test")}
    return Case(Path(path).stem.replace("case-", ""), float(d["fps"]), d["faces"], d["body_faces"], att,
                d["body"].astype(np.float64), d["tracked"].astype(np.float64), clips, json.loads(str(d["info"])))


# ---------------------------------------------------------------------------------------------
# fit


def resolved(case: Case, garment, body):
    from solver.mpm import push_out_of_body

    return push_out_of_body(garment, body, case.body_faces, PENETRATION_OFFSET_M, keep_ids=case.attachment[0])[0]


def simulate(case: Case, rest, clip, materials, dx, substeps, device, start_velocity: bool):
    from solver.fit import tracked_start_velocity
    from solver.mpm import simulate_garment

    tracked, body = case.tracked[clip], case.body[clip]
    start = resolved(case, tracked[0], body[0])
    v0 = tracked_start_velocity(tracked, case.fps) if start_velocity else None
    t = time.perf_counter()
    sim = simulate_garment(rest, case.faces, case.attachment, case.body_faces, body, case.fps, materials, dx=dx,
                           substeps=substeps, device=device, initial_vertices=start, initial_velocities=v0,
                           resolve_initial_penetration=True)
    return sim, time.perf_counter() - t


def run_fit(args):
    from solver.fit import choose_window, fit_garment_physics, tracked_start_velocity
    from solver.mpm import GarmentMaterial

    out = {"experiment": "fit", "machine": machine(args.device), "git_rev": git_rev(), "samples": args.samples,
           "settings": {"substeps": args.substeps, "frames": args.frames, "iterations": args.iterations,
                        "dx_over_extent": args.dx_fraction, "plan": args.variants},
           "prediction": args.prediction, "runs": []}
    deadline = time.time() + args.budget_s
    for case_path in args.case:
        case = load_case(case_path)
        train, test = case.clips["train"], case.clips["test"]
        rest0 = resolved(case, case.tracked[train.start], case.body[train.start])
        extent = float(np.max(rest0.max(0) - rest0.min(0)))
        plan = []
        for item in args.variants:
            variant, _, at = item.partition("@")
            plan.append((variant, float(at) if at else extent * args.dx_fraction))
        for variant, dx in plan:
            if True:
                if time.time() > deadline:
                    print("budget spent; stopping", flush=True)
                    write(args.out, args.tag, out)
                    return
                velocity = variant.startswith("velocity")
                first = choose_window(case.body[train], args.frames, "motion" if variant.endswith("-motion") else "start")
                window = slice(train.start + first, train.start + first + args.frames)
                tracked = case.tracked[window]
                start = resolved(case, tracked[0], case.body[window.start])
                v0 = tracked_start_velocity(tracked, case.fps) if velocity else None
                t = time.perf_counter()
                fit = fit_garment_physics(rest0, case.faces, case.attachment, case.body_faces, case.body[window],
                                          case.fps, tracked, GarmentMaterial(), dx=dx, substeps=args.substeps,
                                          device=args.device, iterations=args.iterations, initial_vertices=start,
                                          initial_velocities=v0)
                fit_s = time.perf_counter() - t
                fitted = fit.material
                run = {"case": case.name, "dx": dx, "extent": extent, "variant": variant,
                       "window_first_frame": window.start,
                       "fit": {"youngs_modulus": fitted.youngs_modulus, "rest_shape_alpha": fitted.rest_shape_alpha,
                               "rms_mm": math.sqrt(2 * fit.fit.cost) * 1e3,
                               "initial_rms_mm": math.sqrt(2 * fit.fit.history[0]["cost"]) * 1e3,
                               "scan": fit.scan, "iterations": fit.fit.iterations,
                               "simulations": fit.fit.evaluations, "substeps": fit.substeps, "wall_s": fit_s,
                               "singular_values": fit.fit.jacobian_singular_values.tolist()},
                       "test": {}}
                # every test run at the fit's substeps, as the pipeline's simulate and eval_physics do
                # ([simulate] substeps = 0): the solver's numerical damping depends on them
                steps = fit.substeps
                run["eval_substeps"] = steps
                edges = free_edges(case.faces, case.attachment[0])
                configs = {"fitted": fitted, "default": GarmentMaterial(), "isotropic": fitted.replace(isotropic=True)}
                for label, mat in configs.items():
                    sim, wall = simulate(case, rest0, test, [mat], dx, steps, args.device, velocity)
                    pred = sim.positions[0].astype(np.float64)
                    st = edge_strain(pred, rest0, edges)
                    run["test"][label] = {"youngs_modulus": mat.youngs_modulus, "wall_s": wall,
                                          "success": bool(sim.ok[0].all()), "p99_strain": max(st["p99"]),
                                          "max_strain": max(st["max"]),
                                          **cd_sequence(pred, case.tracked[test], case.faces, args.samples)}
                sweep_e = [fitted.youngs_modulus * f for f in args.sweep]
                run["oracle"] = []

                def score_sweep(values):
                    # one simulation per E: a batch would run every member at its stiffest member's
                    # substeps, and the solver's numerical damping depends on them
                    for e in values:
                        sim, _ = simulate(case, rest0, test, [fitted.replace(youngs_modulus=e)], dx, steps,
                                          args.device, velocity)
                        pred = sim.positions[0].astype(np.float64)
                        st = edge_strain(pred, rest0, edges)
                        run["oracle"].append({"youngs_modulus": e, "success": bool(sim.ok[0].all()),
                                              "p99_strain": max(st["p99"]), "max_strain": max(st["max"]),
                                              **cd_sequence(pred, case.tracked[test], case.faces, args.samples)})

                score_sweep(sweep_e)
                best = min(run["oracle"], key=lambda r: r["cd_x1e3"])
                if args.refine:
                    score_sweep([best["youngs_modulus"] * 10.0 ** d
                                 for d in (-0.1, -0.075, -0.05, -0.025, 0.025, 0.05, 0.075, 0.1)])
                run["oracle"].sort(key=lambda r: r["youngs_modulus"])
                best = min(run["oracle"], key=lambda r: r["cd_x1e3"])
                run["oracle_best"] = {"youngs_modulus": best["youngs_modulus"], "cd_x1e3": best["cd_x1e3"]}
                out["runs"].append(run)
                write(args.out, args.tag, out)
                te = run["test"]
                print(f"{case.name} dx {dx * 1000:.1f} mm {variant}: E {fitted.youngs_modulus:.3g} a "
                      f"{fitted.rest_shape_alpha:.4f} train rms {run['fit']['initial_rms_mm']:.1f}->"
                      f"{run['fit']['rms_mm']:.1f} mm ({fit_s:.0f} s) | test CD fitted {te['fitted']['cd_x1e3']:.3f} "
                      f"default {te['default']['cd_x1e3']:.3f} iso {te['isotropic']['cd_x1e3']:.3f} oracle "
                      f"{best['cd_x1e3']:.3f} @ {best['youngs_modulus']:.3g}", flush=True)


def write(folder, tag, record):
    Path(folder).mkdir(parents=True, exist_ok=True)
    path = Path(folder) / f"physics-transfer-{tag}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, path)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("truth", "fit"):
        p = sub.add_parser(name)
        p.add_argument("--out", required=True)
        p.add_argument("--device", default="cuda:0")
        p.add_argument("--samples", type=int, default=20_000)
    sub.choices["truth"].add_argument("--smoke", action="store_true", help="3-frame clips at a tenth of the settings, factors 1 and 2: a check of the code path")
    sub.choices["truth"].add_argument("--generated-factor", type=int, default=4,
                                      help="the generated captures' truth at this multiple of the demo's settings")
    f = sub.choices["fit"]
    f.add_argument("--case", nargs="+", default=["demo"])
    f.add_argument("--tag", default="fit")
    f.add_argument("--dx-fraction", type=float, default=0.01)
    f.add_argument("--substeps", type=int, default=400)
    f.add_argument("--frames", type=int, default=25)
    f.add_argument("--iterations", type=int, default=10)
    f.add_argument("--variants", nargs="+", default=["rest", "velocity"],
                   help="runs in order: 'rest' or 'velocity' (the start state), '-motion' appended: the window where "
                        "the body moves most, else the clip's first frames; optionally @DX in metres")
    f.add_argument("--sweep", type=float, nargs="+", default=[0.1, 0.3, 1.0, 3.0, 10.0, 30.0])
    f.add_argument("--no-refine", dest="refine", action="store_false",
                   help="no finer sweep around the sweep's best E (CPU runs)")
    f.add_argument("--budget-s", type=float, default=480)
    f.add_argument("--prediction", default="")
    args = ap.parse_args()
    import warp as wp

    wp.config.quiet = True
    wp.init()
    {"truth": run_truth, "fit": run_fit}[args.cmd](args)


if __name__ == "__main__":
    main()
