"""How the solver's result depends on its time step and grid, and what a fit does with that.

On the sway sheet of tests/fitting (an MPM-made truth, E 1.5e5, alpha 0.96), CPU, a few minutes:
  1. the same material at 24..384 substeps a frame (dx 5 cm): rms to the 384-substep run;
  2. at dx 1.25..10 cm (96 substeps): rms to the 1.25 cm run;
  3. fits of the truth made at dx 1.25 cm, at dx 2.5 / 5 / 10 cm: the E and alpha they find;
  4. the training loss over E at alpha 0.96 and 1.0 (the basin beside the plateau).
Writes bench/results/solver-resolution-cpu.json (docs/physics-transfer.md quotes it).

  python3 bench/solver_resolution.py
"""
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "fitting"))
from bench.benchmeta import git_rev, machine  # noqa: E402
from test_fit_transfer import two_motion_take  # noqa: E402

from solver.fit import fit_garment_physics  # noqa: E402
from solver.mpm import GarmentMaterial, simulate_garment  # noqa: E402


def rms_mm(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)) * 1000)


def main():
    rest, faces, att, bar_faces, take, fps = two_motion_take()
    truth = GarmentMaterial(youngs_modulus=1.5e5, rest_shape_alpha=0.96)
    out = {"machine": machine("cpu"), "git_rev": git_rev(), "scene": "tests/fitting sway sheet, 6x6 vertices, edges 8 cm",
           "material": {"youngs_modulus": truth.youngs_modulus, "rest_shape_alpha": truth.rest_shape_alpha}}

    def run(dx, substeps, frames=10, material=truth):
        r = simulate_garment(rest, faces, att, bar_faces, take[:frames], fps, [material], dx=dx, substeps=substeps,
                             check_depth=False)
        return r.positions[0].astype(float)

    steps = {s: run(0.05, s) for s in (24, 48, 96, 192, 384)}
    out["substeps_dx5cm_rms_to_384_mm"] = {s: rms_mm(p, steps[384]) for s, p in steps.items()}
    grids = {dx: run(dx, 96) for dx in (0.0125, 0.025, 0.05, 0.1)}
    out["dx_96substeps_rms_to_1.25cm_mm"] = {dx: rms_mm(p, grids[0.0125]) for dx, p in grids.items()}
    tracked = simulate_garment(rest, faces, att, bar_faces, take, fps, [truth], dx=0.0125, substeps=96,
                               check_depth=False).positions[0].astype(float)
    out["fits_of_a_dx1.25cm_truth"] = []
    for dx in (0.025, 0.05, 0.1):
        fit = fit_garment_physics(rest, faces, att, bar_faces, take[:10], fps, tracked[:10], GarmentMaterial(), dx=dx,
                                  substeps=96, iterations=8)
        out["fits_of_a_dx1.25cm_truth"].append({"dx": dx, "youngs_modulus": fit.material.youngs_modulus,
                                                "rest_shape_alpha": fit.material.rest_shape_alpha,
                                                "rms_mm": float(np.sqrt(2 * fit.fit.cost) * 1000)})
        print(out["fits_of_a_dx1.25cm_truth"][-1], flush=True)
    reference = simulate_garment(rest, faces, att, bar_faces, take, fps, [truth], dx=0.05, substeps=20,
                                 check_depth=False).positions[0].astype(float)
    es = 10 ** np.arange(4.5, 6.75, 0.125)
    out["loss_over_e"] = {}
    for alpha in (0.96, 1.0):
        sim = simulate_garment(rest, faces, att, bar_faces, take[:10], fps,
                               [truth.replace(youngs_modulus=float(e), rest_shape_alpha=alpha) for e in es],
                               dx=0.05, substeps=20, check_depth=False)
        out["loss_over_e"][str(alpha)] = [{"youngs_modulus": float(e), "rms_mm": rms_mm(p[1:], reference[1:10])}
                                          for e, p in zip(es, sim.positions)]
    path = ROOT / "bench" / "results" / "solver-resolution-cpu.json"
    path.write_text(json.dumps(out, indent=1))
    print(json.dumps({k: v for k, v in out.items() if k.endswith("_mm")}, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
