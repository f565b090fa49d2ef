"""Transfer: parameters fitted on one motion predict another motion of the same material.

The truth is our own MPM at known parameters far from the defaults, simulated as one continuous
take (a sideways sway, then a sway out of the sheet's plane), so the second clip starts moving.
A fit on the first clip must predict the second better than the default parameters do.
"""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sway_scene import sway_scene  # noqa: E402

from solver.fit import fit_garment_physics, tracked_start_velocity  # noqa: E402
from solver.metrics import sequence_metrics  # noqa: E402

DX, SUBSTEPS = 0.05, 20


def two_motion_take(frames_per_clip=10, fps=25.0):
    rest, faces, att, bar_faces, body, _ = sway_scene(n=6, frames=2 * frames_per_clip, fps=fps)
    t = np.arange(2 * frames_per_clip) / fps
    bar = body[0].copy()
    bar[:, 0] -= body[0, 0, 0] - (-0.05)                     # undo the sideways sway of sway_scene
    take = np.repeat(bar[None], len(t), axis=0)
    first = t < frames_per_clip / fps
    take[first, :, 0] += 0.08 * np.sin(2 * np.pi * 1.5 * t[first])[:, None]
    t2 = t[~first] - t[~first][0]
    take[~first, :, 0] += 0.08 * np.sin(2 * np.pi * 1.5 * t[frames_per_clip - 1])
    take[~first, :, 2] += 0.10 * np.sin(2 * np.pi * 2.0 * t2)[:, None]
    return rest, faces, att, bar_faces, take, fps


@pytest.mark.slow
def test_fit_on_one_motion_predicts_another_better_than_defaults():
    from solver.mpm import GarmentMaterial, simulate_garment

    rest, faces, att, bar_faces, take, fps = two_motion_take()
    truth = GarmentMaterial(youngs_modulus=1.5e5, rest_shape_alpha=0.96)
    tracked = simulate_garment(rest, faces, att, bar_faces, take, fps, [truth], dx=DX, substeps=SUBSTEPS,
                               check_depth=False).positions[0].astype(np.float64)
    train, test = slice(0, 10), slice(10, 20)
    fit = fit_garment_physics(rest, faces, att, bar_faces, take[train], fps, tracked[train], GarmentMaterial(),
                              dx=DX, substeps=SUBSTEPS, iterations=8)

    def predict(material):
        # the second clip starts where the take is, moving as its first tracked frames show
        sim = simulate_garment(rest, faces, att, bar_faces, take[test], fps, [material], dx=DX,
                               substeps=fit.substeps, initial_vertices=tracked[test][0],
                               initial_velocities=tracked_start_velocity(tracked[test], fps), check_depth=False)
        assert sim.ok.all()
        return sequence_metrics(sim.positions[0], tracked[test], faces, n_samples=4000)["cd_x1e3"]

    fitted_cd, default_cd = predict(fit.material), predict(GarmentMaterial())
    print(f"test clip CD x 1e3: fitted {fitted_cd:.4f} (E {fit.material.youngs_modulus:.3g}, alpha "
          f"{fit.material.rest_shape_alpha:.4f}), default {default_cd:.4f}")
    assert fitted_cd <= 0.7 * default_cd, (fitted_cd, default_cd, fit.material)


def test_start_velocity_is_second_order():
    """The one-sided difference is exact for a quadratic path (a fall under gravity)."""
    fps = 25.0
    t = np.arange(4)[:, None, None] / fps
    v0, g = np.array([0.3, -0.2, 1.0]), np.array([0.0, -9.81, 0.0])
    x = 0.5 + v0 * t + 0.5 * g * t * t
    assert np.allclose(tracked_start_velocity(x, fps), v0, atol=1e-9)
    assert np.allclose(tracked_start_velocity(x[:2], fps), v0 + 0.5 * g / fps, atol=1e-9)
    assert not np.any(tracked_start_velocity(x[:1], fps))


def test_the_training_window_goes_where_the_body_moves():
    from solver.fit import choose_window, window_motion

    body = np.zeros((30, 4, 3))
    body[12:20, :, 0] = 0.02 * np.arange(8)[:, None]     # still, then 8 frames of a 2 cm/frame move
    body[20:] = body[19]
    assert choose_window(body, 6, "motion") in range(12, 15)    # a window inside the move
    assert choose_window(body, 6, "start") == 0
    assert window_motion(body[:6])["max_displacement_m"] == 0.0   # the clip's start carries no motion
    assert window_motion(body[12:18])["max_displacement_m"] == pytest.approx(0.10)


@pytest.mark.slow
def test_a_truth_beyond_the_scan_is_reached_by_extending_it():
    """A cloth 100x softer than the base E: the scan's softest member is its best, so the scan
    steps on past that end until the minimum is bracketed, and the fit recovers E."""
    from solver.fit import SCAN_DECADES
    from solver.mpm import GarmentMaterial, simulate_garment

    rest, faces, att, bar_faces, take, fps = two_motion_take()
    truth = GarmentMaterial(youngs_modulus=1.0e4, rest_shape_alpha=1.0)
    assert truth.youngs_modulus < GarmentMaterial().youngs_modulus * 10 ** min(SCAN_DECADES)
    tracked = simulate_garment(rest, faces, att, bar_faces, take, fps, [truth], dx=DX, substeps=SUBSTEPS,
                               check_depth=False).positions[0].astype(np.float64)
    train = slice(0, 10)
    fit = fit_garment_physics(rest, faces, att, bar_faces, take[train], fps, tracked[train], GarmentMaterial(),
                              dx=DX, substeps=SUBSTEPS, iterations=6, fit_alpha=False)
    scanned = sorted(10 ** e for e, _ in fit.scan)
    assert len(scanned) > len(SCAN_DECADES) and scanned[0] < truth.youngs_modulus
    assert truth.youngs_modulus / 1.5 <= fit.material.youngs_modulus <= truth.youngs_modulus * 1.5, fit.material
