"""Run by test_tile_emulation.py in a process with AVATARBAKE_TILE_EMULATION=1: the tiled P2G
and collider splat on the CPU through the tile path (kernels.py), against the plain kernels.
Prints one JSON line."""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

wp.config.quiet = True

from solver.mpm import GarmentMaterial, MPMSolver, SolverConfig, build_model, initial_state, kernels, simulate_garment  # noqa: E402
from solver_scenes import CLOTH, icosphere, sheet, static_frames  # noqa: E402


def p2g_grid(config):
    """Two instances of a 41x41 sheet (more than one tile's reach), one P2G."""
    v, f = sheet(41, 41, 0.6, 0.6, 0.0)
    model = build_model(v, f, [GarmentMaterial(), GarmentMaterial()])
    solver = MPMSolver(model, 0.02, config)
    state = initial_state(model, np.stack([v, v + [0.03, 0.05, -0.02]]))
    state.v.assign(np.random.default_rng(3).normal(0.0, 0.3, (2 * len(v), 3)).astype(np.float32))
    solver.fit_grid(state)
    solver.transfer_p2g(state, 1e-4)
    return solver.grid_mv.numpy()


def drop(config):
    """Two instances with an attached corner falling onto a sphere (tiled splat, attachments)."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(11, 11, 0.24, 0.24, 0.11)
    top = int(np.argmax(sv[sf].mean(axis=1)[:, 1]))
    pin = int(np.argmin(np.linalg.norm(v - sv[sf[top]].mean(axis=0), axis=1)))
    attachment = ([pin], [top], [[1 / 3, 1 / 3, 1 / 3]], [0.03])
    return simulate_garment(v, f, attachment, sf, static_frames(sv, 5), 25.0, [CLOTH, CLOTH], 0.025, 10, config=config)


out = {"emulation": kernels.TILE_EMULATION}
for margin in (0, 4):
    plain = p2g_grid(SolverConfig(margin_cells=margin))
    tiled = p2g_grid(SolverConfig(margin_cells=margin, p2g_tile=True))
    out[f"p2g_margin{margin}_rel"] = float(np.abs(tiled - plain).max() / np.abs(plain).max())
    out[f"p2g_margin{margin}_mass"] = float(plain[:, 3].sum())
a = drop(SolverConfig())
b = drop(SolverConfig(p2g_tile=True, splat_tile=True))
out["drop_success"] = bool(a.success.all() and b.success.all())
out["drop_motion"] = float(np.abs(a.positions[:, -1] - a.positions[:, 0]).max())
out["drop_max_diff"] = float(np.abs(a.positions - b.positions).max())
print(json.dumps(out))
