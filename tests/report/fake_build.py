"""Small fake stage outputs for the report builder: each folder has the files its stage writes
(in the formats the issues fix) and an ``avatarbake.provenance.json`` like the engine writes.

Numbers are drawn from a seeded generator so that a value shown in the page can only have come
from these files.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

STAGE_FOLDERS = ("ingest", "fit_physics", "simulate[test]", "render[test]", "eval_physics",
                 "eval_appearance", "stress", "speed_error", "peer")


def _prov(folder: Path, task: str, wall_s: float, info: dict, params: dict | None = None, motion=None,
          created: str = "2026-12-14T04:00:00+00:00") -> None:
    stage = task.split("[")[0]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "avatarbake.provenance.json").write_text(json.dumps({
        "tool": "avatarbake", "task": task, "stage": stage, "version": 1, "key": "0" * 64,
        "params": params or {}, "motion": motion, "created": created, "host": "fakehost",
        "wall_s": wall_s, "info": info, "outputs": {}}, indent=1))


def _png(path: Path, rgba: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgba[..., [2, 1, 0, 3]])


def _garment_grid(n=5, size=0.4, y0=1.0):
    xs, ys = np.meshgrid(np.linspace(-size / 2, size / 2, n), np.linspace(y0 - size, y0, n))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], axis=1)
    f = []
    for j in range(n - 1):
        for i in range(n - 1):
            a = j * n + i
            f += [[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]
    return v, np.asarray(f, np.int64)


def make_fake_build(root: Path, seed: int = 0, skip: tuple[str, ...] = ()) -> dict[str, Path]:
    """Write fake stage folders under ``root``; returns the inputs dict the engine would pass."""
    rng = np.random.default_rng(seed)
    r = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    inputs: dict[str, Path] = {}
    n_frames, frame_start = 4, 4

    def want(name):
        return name not in skip

    garment, faces = _garment_grid()
    body = np.concatenate([garment + [0, 0, -0.05], garment + [0, 0.5, -0.05]])
    tracked = np.stack([garment + [0.01 * k, 0, 0] for k in range(n_frames + frame_start)])
    if want("ingest"):
        d = root / "ingest"
        d.mkdir(parents=True)
        with open(d / "capture.npz", "wb") as fh:
            np.savez(fh, fps=np.float64(25.0), frame_range=np.array([0, n_frames + frame_start - 1]),
                     garment_frames=tracked, garment_faces=faces)
        (d / "capture.json").write_text(json.dumps({"clips": [
            {"name": "train", "start": 0, "end": frame_start - 1},
            {"name": "test", "start": frame_start, "end": frame_start + n_frames - 1}]}))
        _prov(d, "ingest", r(0.5, 2), {"frames": 8, "cameras": 2}, {"path": "capture"},
              created="2026-12-14T04:00:01+00:00")
        inputs["ingest"] = d
    if want("fit_physics"):
        d = root / "fit_physics"
        d.mkdir(parents=True)
        (d / "physics.json").write_text(json.dumps({"physics": {
            "youngsModulus": r(5e5, 2e6), "density": 300.0, "restShapeAlpha": r(0.9, 1.0)}, "body_friction": 0.5}))
        (d / "fit.json").write_text(json.dumps({"rms_m": r(1e-3, 5e-3), "identifiable": ["youngs_modulus/density"]}))
        _prov(d, "fit_physics", r(30, 60), {"device": "cpu"}, {"device": "cpu"}, created="2026-12-14T04:00:02+00:00")
        inputs["fit_physics"] = d
    if want("simulate"):
        d = root / "simulate" / "test"
        d.mkdir(parents=True)
        sim = tracked[frame_start:] + rng.normal(0, 0.005, tracked[frame_start:].shape)
        with open(d / "garment.npz", "wb") as fh:
            np.savez(fh, positions=sim.astype(np.float32), body_vertices=np.stack([body] * n_frames).astype(np.float32),
                     frame_start=np.int64(frame_start), fps=np.float64(25.0))
        (d / "simulate.json").write_text(json.dumps({"solver": {"grid_dims": [10, 10, 10]}}))
        _prov(d, "simulate[test]", r(5, 20), {"device": "cpu", "frames": n_frames,
                                              "frame_s": [r(1, 2) for _ in range(n_frames - 1)]},
              {"dx": 0.04, "substeps": 20, "device": "cpu", "train_clip": "train", "max_frames": 0},
              motion={"name": "test", "source": "capture:test"}, created="2026-12-14T04:00:03+00:00")
        inputs["simulate[test]"] = d
    if want("render"):
        d = root / "render" / "test"
        frames = list(range(frame_start, frame_start + n_frames))
        for cam in ("cam0", "turntable"):
            for i, f in enumerate(frames):
                img = np.zeros((24, 16, 4), np.uint8)
                img[4:20, 3:13] = [40 * i + 60, 120, 200, 255]
                _png(d / "frames" / cam / f"{f:05d}.png", img)
        (d / "render.json").write_text(json.dumps({"motion": "test", "frames": frames, "cameras": ["cam0", "turntable"],
                                                   "no_shadow": True, "width": 16, "height": 24, "video": None}))
        _prov(d, "render[test]", r(2, 9), {"device": "cpu", "frames": n_frames, "ms_per_render": r(5, 50)},
              {"device": "cpu"},
              motion={"name": "test", "source": "capture:test"}, created="2026-12-14T04:00:04+00:00")
        inputs["render[test]"] = d
    if want("eval_physics"):
        d = root / "eval_physics"
        d.mkdir(parents=True)
        data = {label: {"cd_x1e3": r(0.1, 10), "fscore": r(80, 100)} for label in ("fitted", "default", "isotropic")}
        data.update(motion="test", frames=n_frames, samples=2000,
                    success={"fitted": True, "default": True, "isotropic": True})
        (d / "eval_physics.json").write_text(json.dumps(data))
        _prov(d, "eval_physics", r(5, 20), {"cd_fitted": data["fitted"]["cd_x1e3"]}, {"motion": "test"},
              created="2026-12-14T04:00:05+00:00")
        inputs["eval_physics"] = d
    if want("eval_appearance"):
        d = root / "eval_appearance"
        d.mkdir(parents=True)
        (d / "eval_appearance.json").write_text(json.dumps({
            "psnr": r(20, 35), "ssim": r(0.8, 0.99), "psnr_no_shadow": r(20, 35), "ssim_no_shadow": r(0.8, 0.99),
            "cameras": 2, "frames": n_frames, "motion": "test"}))
        _prov(d, "eval_appearance", r(1, 5), {"psnr": 1.0}, created="2026-12-14T04:00:06+00:00")
        inputs["eval_appearance"] = d
    if want("stress"):
        d = root / "stress"
        d.mkdir(parents=True)
        cases = [{"name": "teleport", "ok": True, "frames": 8, "failed_frame": None, "reason": ""},
                 {"name": "spin", "ok": True, "frames": 10, "failed_frame": None, "reason": ""},
                 {"name": "self_intersecting_body", "ok": False, "frames": 6, "failed_frame": 3,
                  "reason": "frame 3: vertex 6.1 cm inside the body (> dx = 5.0 cm)"}]
        (d / "stress.json").write_text(json.dumps({"cases": cases, "success_rate": 2 / 3, "scale": "ci", "device": "cpu"}))
        _prov(d, "stress", r(20, 90), {"device": "cpu"}, {"device": "cpu"}, created="2026-12-14T04:00:07+00:00")
        inputs["stress"] = d
    if want("speed_error"):
        d = root / "speed_error"
        d.mkdir(parents=True)
        settings = []
        for dx in (0.08, 0.04, 0.02):
            for n in (10, 40):
                settings.append({"dx": dx, "substeps": n, "substeps_taken": [max(n, 30)] * 3,
                                 "s_per_frame": 0.01 * n / dx * r(0.9, 1.1),     # spans > 1 decade
                                 "cd_x1e3_vs_gt": r(0.2, 0.5) + dx * 20, "fscore_vs_gt": r(90, 100),
                                 "cd_x1e3_vs_finest": 0.0 if (dx, n) == (0.02, 40) else dx * 10 * r(0.5, 1.5),
                                 "fscore_vs_finest": r(95, 100), "success": True, "reasons": [], "grid_nodes": 1000,
                                 "default": (dx, n) == (0.04, 40), "finest": (dx, n) == (0.02, 40)})
        (d / "speed_error.json").write_text(json.dumps({
            "motion": "test", "frames": n_frames, "device": "cpu", "host": "fakehost", "samples": 2000,
            "metric_frames": "simulated frames 1..K-1", "time": "median wall time of one simulated frame",
            "default": {"dx": 0.04, "substeps": 40, "from": "params"}, "finest": {"dx": 0.02, "substeps": 40},
            "settings": settings}))
        _prov(d, "speed_error", r(20, 90), {"device": "cpu"}, {"device": "cpu"}, created="2026-12-14T04:00:08+00:00")
        inputs["speed_error"] = d
    if want("peer"):
        d = root / "peer"
        d.mkdir(parents=True)
        rows = [{"name": "newton_vbd", "label": "Newton VBD (default material)", "substeps": 20, "iterations": 10,
                 "s_per_frame": r(10, 30), "cd_x1e3": r(0.2, 3), "fscore": r(80, 100), "ok": True, "reason": ""},
                {"name": "ours_dense", "label": "ours, dense grid (reference layout)", "dx": 0.04, "substeps": 20,
                 "s_per_frame": r(1, 5), "cd_x1e3": r(0.2, 3), "fscore": r(80, 100), "grid_nodes": 125000,
                 "ok": True, "reason": ""},
                {"name": "ours_moving_box", "label": "ours, moving box (simulate stage)", "dx": 0.04, "substeps": 20,
                 "s_per_frame": r(0.5, 2), "cd_x1e3": r(0.2, 3), "fscore": r(80, 100), "grid_nodes": 20000,
                 "ok": True, "reason": "", "timing_source": "simulate[test]/simulate.json"}]
        (d / "peer.json").write_text(json.dumps({"motion": "test", "frames": 3, "device": "cpu", "rows": rows,
                                                 "metric_frames": "frames 1..K-1", "time": "median"}))
        _prov(d, "peer", r(30, 90), {"device": "cpu"}, {"device": "cpu"}, created="2026-12-14T04:00:09+00:00")
        inputs["peer"] = d
    return inputs


def resolve(report: dict, key: str):
    """The value at a data-key path (dots; list items by index) in report.json."""
    value = report
    for part in key.split("."):
        value = value[int(part)] if isinstance(value, list) else value[part]
    return value


def shown_matches(text: str, value) -> bool:
    """Whether a number as the page shows it equals the JSON value (4 significant digits)."""
    text = text.strip()
    if value is None:
        return text == "—"
    if isinstance(value, bool):
        return text == ("yes" if value else "no")
    try:
        shown = float(text)
    except ValueError:
        return False
    return abs(shown - float(value)) <= 1e-3 * abs(float(value)) + 1e-12
