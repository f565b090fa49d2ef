"""Levenberg–Marquardt on a residual vector whose evaluations come in batches.

The garment simulator runs several parameter sets in one launch, so each iteration asks for
one batch holding the current point and its forward-difference neighbours (the Jacobian), then
one batch of trial steps at several damping values; the best trial is accepted if it lowers
the cost. Parameters live in a transformed space (e.g. log E) chosen by the caller.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

# evaluate(thetas (B, P)) -> residuals (B, R); rows of non-finite values mark failed runs.
BatchResiduals = Callable[[np.ndarray], np.ndarray]


@dataclass
class FitResult:
    theta: np.ndarray
    cost: float                         # 0.5 * |r|^2 / R  (half the mean squared residual)
    history: list = field(default_factory=list)
    iterations: int = 0
    evaluations: int = 0                # single simulations run (batch members)
    batches: int = 0                    # batched launches
    converged: bool = False
    jacobian_singular_values: np.ndarray | None = None
    wall_s: float = 0.0


def _cost(r: np.ndarray) -> float:
    if not np.all(np.isfinite(r)):
        return float("inf")
    return 0.5 * float(r @ r) / max(len(r), 1)


def levenberg_marquardt(evaluate: BatchResiduals, theta0, steps, lower=None, upper=None,
                        max_iterations: int = 30, dampings=(1e-3, 1e-1, 1e1),
                        rel_tolerance: float = 1e-4, progress=None) -> FitResult:
    """Minimise |r(theta)|^2 with forward-difference Jacobians, batched.

    steps: finite-difference step per parameter (in theta's space). lower/upper: box bounds.
    Stops when the relative cost decrease of an accepted step is below rel_tolerance, when
    no trial improves at the largest damping, or after max_iterations.
    """
    started = time.perf_counter()
    theta = np.asarray(theta0, dtype=np.float64).copy()
    steps = np.asarray(steps, dtype=np.float64)
    n = len(theta)
    lo = np.full(n, -np.inf) if lower is None else np.asarray(lower, float)
    hi = np.full(n, np.inf) if upper is None else np.asarray(upper, float)
    result = FitResult(theta=theta, cost=float("inf"))
    cost = None
    for iteration in range(max_iterations):
        # Forward differences step away from the nearer bound so every probe is in the box.
        signs = np.where(theta + steps <= hi, 1.0, -1.0)
        probes = np.vstack([theta] + [theta + signs[i] * steps[i] * np.eye(n)[i] for i in range(n)])
        residuals = evaluate(probes)
        result.batches += 1
        result.evaluations += len(probes)
        r0 = residuals[0]
        cost = _cost(r0)
        if not np.isfinite(cost):
            raise FloatingPointError(f"simulation failed at the current parameters {theta}")
        jac = np.stack([(residuals[i + 1] - r0) / (signs[i] * steps[i]) for i in range(n)], axis=1)
        if not np.all(np.isfinite(jac)):
            bad = [i for i in range(n) if not np.all(np.isfinite(jac[:, i]))]
            jac[:, bad] = 0.0
        result.jacobian_singular_values = np.linalg.svd(jac / np.sqrt(len(r0)), compute_uv=False)
        jtj, jtr = jac.T @ jac, jac.T @ r0
        scale = np.maximum(np.diag(jtj), 1e-12 * max(np.max(np.diag(jtj)), 1e-30))
        trials = []
        for damping in dampings:
            delta = np.linalg.solve(jtj + damping * np.diag(scale), -jtr)
            trials.append(np.clip(theta + delta, lo, hi))
        trials = np.vstack(trials)
        trial_costs = [_cost(r) for r in evaluate(trials)]
        result.batches += 1
        result.evaluations += len(trials)
        best = int(np.argmin(trial_costs))
        record = {"iteration": iteration, "theta": theta.tolist(), "cost": cost,
                  "trial_costs": trial_costs, "singular_values": result.jacobian_singular_values.tolist()}
        result.history.append(record)
        result.iterations = iteration + 1
        if progress:
            progress(iteration + 1, max_iterations, cost)
        if trial_costs[best] >= cost:
            result.converged = True          # no damping improves: at a (local) minimum
            break
        decrease = (cost - trial_costs[best]) / max(cost, 1e-300)
        theta, cost = trials[best], trial_costs[best]
        if decrease < rel_tolerance:
            result.converged = True
            break
    result.theta, result.cost = theta, float(cost)
    result.wall_s = time.perf_counter() - started
    return result


@dataclass
class GarmentFit:
    material: object                    # the fitted GarmentMaterial
    fit: FitResult
    parametrisation: list
    initial_theta: list
    scan: list                          # [(log10 E, cost)] of the coarse scan
    substeps: int                       # substeps per frame every fitting simulation used


def elastic_substeps(rest_vertices, faces, material, dx: float, fps: float) -> int:
    """Substeps per frame the elastic CFL bound needs for ``material`` (no simulation run)."""
    import math

    from solver.mpm import MPMSolver, build_model

    model = build_model(rest_vertices, faces, [material], device="cpu")
    return int(math.ceil((1.0 / fps) / MPMSolver(model, dx).elastic_dt() - 1e-9))


def tracked_start_velocity(tracked, fps: float) -> np.ndarray:
    """Velocity (V, 3) [m/s] of a tracked sequence at its first frame: the one-sided
    second-order difference (-3 x0 + 4 x1 - x2) / (2 dt), or (x1 - x0) / dt with two frames.

    A captured garment is seldom at rest when a clip starts; a simulation started at rest from a
    moving frame spends its first frames catching up, and a fit then blames the material.
    """
    x = np.asarray(tracked, dtype=np.float64)
    if x.shape[0] < 2:
        return np.zeros(x.shape[1:])
    if x.shape[0] == 2:
        return (x[1] - x[0]) * fps
    return (-3.0 * x[0] + 4.0 * x[1] - x[2]) * (0.5 * fps)


def window_motion(body_frames) -> dict:
    """How much a window of body frames (N, Vb, 3) moves: the largest displacement of any body
    vertex from the first frame [m], and the mean squared frame-to-frame vertex displacement [m^2]
    (kinetic energy per unit mass times the frame time squared, times 2)."""
    b = np.asarray(body_frames, dtype=np.float64)
    if b.shape[0] < 2:
        return {"max_displacement_m": 0.0, "mean_step_sq_m2": 0.0}
    disp = float(np.linalg.norm(b - b[:1], axis=2).max())
    steps = float(np.mean(np.sum((b[1:] - b[:-1]) ** 2, axis=2)))
    return {"max_displacement_m": disp, "mean_step_sq_m2": steps}


def choose_window(body_frames, frames: int, how: str = "motion") -> int:
    """First frame (index into body_frames) of a `frames`-long training window.

    'start': 0. 'motion': the window whose body moves most (the largest sum of squared
    frame-to-frame vertex displacements, i.e. kinetic energy), so a clip that begins standing
    still does not train on the garment settling alone.
    """
    b = np.asarray(body_frames, dtype=np.float64)
    n = b.shape[0]
    frames = min(int(frames), n)
    if how == "start" or frames >= n:
        return 0
    if how != "motion":
        raise ValueError(f"window choice must be 'motion' or 'start', got {how!r}")
    step_energy = np.mean(np.sum((b[1:] - b[:-1]) ** 2, axis=2), axis=1)   # (n - 1,)
    sums = np.convolve(step_energy, np.ones(frames - 1), mode="valid")      # window k: steps k..k+frames-2
    return int(np.argmax(sums))


# The coarse scan in log10 E relative to the base material. The loss in E has a narrow basin
# (a quarter decade wide) beside a plateau where the cloth is inextensible and E no longer
# matters, so half-decade steps can step over the basin and settle on the plateau.
SCAN_DECADES = tuple(float(d) for d in np.arange(-1.5, 0.76, 0.25))
# When the scan's best is at one of its ends, it is extended past that end by this many
# members at the scan's step (one more batch), up to max_scan_extensions times, never beyond
# MAX_SCAN_DECADES from the base E (1e6 Pa: 1e3 to 1e9 Pa).
SCAN_EXTENSION = 4
MAX_SCAN_DECADES = 3.0


def fit_garment_physics(rest_vertices, faces, attachment, body_faces, body_frames, fps, tracked,
                        base_material, dx: float, substeps: int, device: str = "cpu",
                        iterations: int = 30, fit_alpha: bool = True, progress=None,
                        scan_decades=SCAN_DECADES, half_width: float = 0.25, max_scan_extensions: int = 3,
                        initial_vertices=None, initial_velocities=None) -> GarmentFit:
    """Fit theta = (log10 E[, alpha]) so the simulated garment matches ``tracked`` (N, V, 3).

    Density, shear and normal stiffness stay at ``base_material``'s values: only stiffness to
    density ratios are identifiable (see stages/fit_physics.py). Frame 0 of ``tracked`` is the
    rest shape and start state are ``rest_vertices`` (frame 0 of ``tracked``, resolved out of the
    body by the caller where needed); the residual is every later frame's positions, in metres.

    The sway of a garment makes the loss oscillate in E, so a batched coarse scan over
    ``scan_decades`` (relative to the base E; extended past an end that holds the best member,
    up to ``max_scan_extensions`` batches) picks the basin, then LM refines within
    +-half_width decades of it. Every simulation of the refinement uses one substep count, the
    one the stiffest allowed E needs: the explicit solver's result depends on dt, and letting dt
    follow E would put steps in the loss that finite differences read as slopes.
    initial_vertices (V, 3): the start state where it is not the rest shape (a window that
    starts later in the clip than the frame the rest shape was taken from); default
    ``rest_vertices``. initial_velocities (V, 3): the garment's velocity at frame 0
    (tracked_start_velocity); None starts it at rest.
    """
    import math

    from solver.mpm import simulate_garment

    tracked = np.asarray(tracked, dtype=np.float64)
    start_vertices = rest_vertices if initial_vertices is None else initial_vertices

    def materials(thetas):
        mats = []
        for theta in thetas:
            kw = {"youngs_modulus": float(10.0 ** theta[0])}
            if fit_alpha:
                kw["rest_shape_alpha"] = float(theta[1])
            mats.append(base_material.replace(**kw))
        return mats

    def residuals(thetas, steps):
        result = simulate_garment(rest_vertices, faces, attachment, body_faces, body_frames, fps,
                                  materials(thetas), dx=dx, substeps=steps, device=device,
                                  initial_vertices=start_vertices, initial_velocities=initial_velocities,
                                  resolve_initial_penetration=True)
        rows = (result.positions[:, 1:].astype(np.float64) - tracked[None, 1:]).reshape(len(thetas), -1)
        rows[~result.ok.all(axis=1)] = np.nan
        return rows

    log_e = math.log10(base_material.youngs_modulus)
    alpha0 = [base_material.rest_shape_alpha] if fit_alpha else []
    scan_thetas = np.array([[log_e + d] + alpha0 for d in scan_decades])
    scan_costs = [_cost(r) for r in residuals(scan_thetas, substeps)]
    batches = 1
    # A best member at an end of the scan is no bracket: the minimum may lie beyond it (a cloth
    # much stiffer or softer than the base). Step on past that end, one batch at a time.
    for _ in range(max_scan_extensions):
        best = int(np.nanargmin(scan_costs)) if np.isfinite(scan_costs).any() else -1
        if best not in (0, len(scan_thetas) - 1) or len(scan_thetas) < 2:
            break
        step = float(np.min(np.diff(np.sort(scan_thetas[:, 0]))))
        direction = 1.0 if best == int(np.argmax(scan_thetas[:, 0])) else -1.0
        edge = scan_thetas[best, 0]
        more = np.array([[edge + direction * step * (k + 1)] + alpha0 for k in range(SCAN_EXTENSION)])
        more = more[np.abs(more[:, 0] - log_e) <= MAX_SCAN_DECADES]
        if not len(more):
            break
        scan_thetas = np.vstack([scan_thetas, more])
        scan_costs = scan_costs + [_cost(r) for r in residuals(more, substeps)]
        batches += 1
        order = np.argsort(scan_thetas[:, 0])
        scan_thetas, scan_costs = scan_thetas[order], [scan_costs[i] for i in order]
    start = scan_thetas[int(np.nanargmin(scan_costs))]
    lower = [start[0] - half_width] + ([0.8] if fit_alpha else [])
    upper = [start[0] + half_width] + ([1.2] if fit_alpha else [])
    fixed_steps = max(int(substeps), elastic_substeps(rest_vertices, faces, materials([upper])[0], dx, fps))
    fit = levenberg_marquardt(lambda t: residuals(t, fixed_steps), start, [0.05] + ([0.005] if fit_alpha else []),
                              lower, upper, max_iterations=iterations, progress=progress)
    fit.evaluations += len(scan_thetas)
    fit.batches += batches
    names = ["log10_youngs_modulus"] + (["rest_shape_alpha"] if fit_alpha else [])
    return GarmentFit(materials([fit.theta])[0], fit, names, [log_e] + alpha0,
                      [(float(t[0]), float(c)) for t, c in zip(scan_thetas, scan_costs)], fixed_steps)
