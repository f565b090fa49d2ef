"""The report builder behind stage `report` (not a stage): gathers what the build measured into
``report.json`` and a self-contained ``index.html`` (images as PNG files beside it).

Every number comes from an input folder; the only constants are the method's published figures
in :data:`PUBLISHED`, labelled as such. Each shown number sits in an element with a
``data-key`` attribute: the dotted path of the same value in ``report.json`` (list items by
index), so a browser test can compare the page with the JSON.

    build_report(inputs: dict[str, Path], out: Path, params=None) -> dict

``inputs`` maps input names as the engine gives them (``eval_physics``, ``render[test]``, ...)
to published stage folders; any of them may be absent.
"""
from __future__ import annotations

import html
import json
import math
import shutil
from pathlib import Path
from typing import Any

# ---- the only typed numbers: the method's published figures (other data) ------------------
PUBLISHED: dict[str, Any] = {
    "label": "published figures, ActorsHQ/4D-DRESS, other data",
    "source": "MPMAvatar (NeurIPS 2025, arXiv 2510.01619): main results, simulation and ablation tables "
              "(reference/mpmavatar-paper-summary.txt)",
    "accuracy": [
        {"dataset": "ActorsHQ", "method": "PhysAvatar", "cd_x1e3": 0.55, "fscore": 92.9, "psnr": 30.2, "ssim": 0.957},
        {"dataset": "ActorsHQ", "method": "MPMAvatar", "cd_x1e3": 0.42, "fscore": 95.7, "psnr": 32.0, "ssim": 0.963},
        {"dataset": "4D-DRESS", "method": "PhysAvatar", "cd_x1e3": 0.37, "fscore": 96.6, "psnr": 33.2, "ssim": 0.976},
        {"dataset": "4D-DRESS", "method": "MPMAvatar", "cd_x1e3": 0.33, "fscore": 97.2, "psnr": 34.1, "ssim": 0.977},
    ],
    "simulation": [
        {"method": "PhysAvatar", "success_rate_pct": 37.6, "s_per_frame": 170.0},
        {"method": "MPMAvatar", "success_rate_pct": 100.0, "s_per_frame": 1.1},
    ],
    "ablation": [  # ActorsHQ
        {"config": "full", "cd_x1e3": 0.42, "psnr": 32.0},
        {"config": "− anisotropy", "cd_x1e3": 6.24, "psnr": 28.7},
        {"config": "− physics", "cd_x1e3": 0.69, "psnr": 31.0},
        {"config": "− shadow", "cd_x1e3": None, "psnr": 31.8},
    ],
}

PROVENANCE = "avatarbake.provenance.json"
FILMSTRIP_FRAMES = 6
OVERLAY_FRAMES = 4


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def _fanned(inputs: dict, stage: str) -> dict[str, Path]:
    """``{motion: folder}`` of a fan-out stage's inputs (``render[test]`` -> ``test``)."""
    prefix = stage + "["
    return {k[len(prefix):-1]: Path(v) for k, v in inputs.items() if k.startswith(prefix) and k.endswith("]")}


def _num(v):
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


# ---- collection ------------------------------------------------------------------------


def collect_accuracy(inputs: dict) -> dict:
    """(a) per test motion: full / - anisotropy / - physics / - shadow with CD, F, PSNR, SSIM."""
    ep = _read_json(Path(inputs["eval_physics"]) / "eval_physics.json") if "eval_physics" in inputs else None
    ea = _read_json(Path(inputs["eval_appearance"]) / "eval_appearance.json") if "eval_appearance" in inputs else None
    motions: dict[str, dict] = {}

    def geo(label):
        return ({"cd_x1e3": _num(ep[label]["cd_x1e3"]), "fscore": _num(ep[label]["fscore"])}
                if ep and label in ep else {"cd_x1e3": None, "fscore": None})

    none_img = {"psnr": None, "ssim": None}
    if ep is not None:
        m = ep.get("motion", "test")
        motions.setdefault(m, {})["geometry_frames"] = ep.get("frames")
        motions[m]["samples"] = ep.get("samples")
        motions[m]["success"] = ep.get("success")
    if ea is not None:
        m = ea.get("motion") or (ep or {}).get("motion", "test")
        motions.setdefault(m, {}).update(image_frames=ea.get("frames"), cameras=ea.get("cameras"))
    for m, entry in motions.items():
        g_ok = ep is not None and ep.get("motion", "test") == m
        i_ok = ea is not None and (ea.get("motion") or (ep or {}).get("motion", "test")) == m
        img = (lambda sfx: {"psnr": _num(ea.get("psnr" + sfx)), "ssim": _num(ea.get("ssim" + sfx))}) if i_ok else (lambda sfx: dict(none_img))
        blank = {"cd_x1e3": None, "fscore": None}
        entry["rows"] = [
            {"config": "full", "what": "fitted physics, anisotropic, quasi-shadow",
             **(geo("fitted") if g_ok else blank), **img("")},
            {"config": "− anisotropy", "what": "isotropic model (geometry only)",
             **(geo("isotropic") if g_ok else blank), **none_img},
            {"config": "− physics", "what": "default parameters, not fitted (geometry only)",
             **(geo("default") if g_ok else blank), **none_img},
            {"config": "− shadow", "what": "no quasi-shadowing (images only)", **blank,
             **(img("_no_shadow") if i_ok else none_img)},
        ]
        oracle = (ep or {}).get("oracle") if g_ok else None
        if oracle and oracle.get("best"):
            best = oracle["best"]
            entry["rows"].append({"config": "oracle E", "what": f"best E of a sweep on this motion itself "
                                  f"(E = {best['youngs_modulus']:.3g} Pa, the rest as fitted): a bound, not a method",
                                  "cd_x1e3": _num(best["cd_x1e3"]), "fscore": _num(best["fscore"]), **none_img})
        if g_ok:
            entry["settings"] = ep.get("settings")
            entry["checks"] = ep.get("checks")
            curves = {label: ep[label].get("per_frame_cd_x1e3") for label in ("fitted", "default", "isotropic")
                      if isinstance(ep.get(label), dict)}
            if oracle and oracle.get("best"):
                curves["oracle"] = oracle["best"].get("per_frame_cd_x1e3")
            entry["curves"] = {k: v for k, v in curves.items() if v}
    return motions


def plot_cd_curves(curves: dict, path: Path, motion: str) -> None:
    """Per-frame CD x 1e3 of each configuration on the test motion."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6))
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.15, top=0.88)
    styles = {"fitted": ("#c44e52", "-"), "default": ("#4c72b0", "--"), "isotropic": ("#8172b2", ":"),
              "oracle": ("#55a868", "-.")}
    for label, values in curves.items():
        color, ls = styles.get(label, ("#333", "-"))
        ax.plot(range(len(values)), values, ls, color=color, label=label, lw=1.6)
    ax.set_xlabel(f"frame of motion {motion}")
    ax.set_ylabel("CD×10³ [10⁻³ m²]")
    ax.set_title("per-frame geometry error against the tracked garment", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def collect_stress(inputs: dict) -> dict | None:
    if "stress" not in inputs:
        return None
    data = _read_json(Path(inputs["stress"]) / "stress.json")
    if data is None:
        return None
    cases = [{k: c.get(k) for k in ("name", "ok", "frames", "failed_frame", "reason")} for c in data.get("cases", [])]
    rate = data.get("success_rate")
    return {"cases": cases, "success_rate": rate,
            "success_rate_pct": None if rate is None else 100.0 * rate,
            "n_ok": sum(bool(c["ok"]) for c in cases), "n_cases": len(cases),
            "scale": data.get("scale"), "device": data.get("device")}


def collect_stages(inputs: dict) -> list[dict]:
    """(d) per-stage wall time and device, from each input's provenance."""
    rows = []
    for name, folder in inputs.items():
        prov = _read_json(Path(folder) / PROVENANCE)
        if prov is None:
            continue
        info = prov.get("info") or {}
        params = prov.get("params") or {}
        device = info.get("device") or params.get("device")
        rows.append({"task": prov.get("task", name), "stage": prov.get("stage", name.split("[")[0]),
                     "wall_s": _num(prov.get("wall_s")), "device": device or "not recorded (host)",
                     "device_recorded": device is not None, "created": prov.get("created"),
                     "host": prov.get("host"),
                     "info": {k: v for k, v in info.items() if isinstance(v, (int, float, str, bool)) or v is None}})
    rows.sort(key=lambda r: (r["created"] or "", r["task"]))
    return rows


def collect_fit(inputs: dict) -> dict | None:
    if "fit_physics" not in inputs:
        return None
    physics = _read_json(Path(inputs["fit_physics"]) / "physics.json") or {}
    fit = _read_json(Path(inputs["fit_physics"]) / "fit.json") or {}
    return {"physics": physics.get("physics"), "rms_m": fit.get("rms_m"), "initial_rms_m": fit.get("initial_rms_m"),
            "identifiable": fit.get("identifiable"), "iterations": fit.get("iterations"),
            "simulations": fit.get("simulations")}


# ---- figures ---------------------------------------------------------------------------


def _spans_decades(values) -> bool:
    v = [x for x in values if x is not None and x > 0]
    return len(v) >= 2 and max(v) / min(v) >= 10.0


def _plain_log_ticks(axis) -> None:
    """Log-axis ticks at 1, 2, 5 x 10^k written as plain numbers, no minor labels."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(NullFormatter())


def plot_speed_error(data: dict, path: Path) -> dict:
    """Per-frame time vs CD x 1e3 (vs ground truth, vs the finest setting); the default marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = data["settings"]
    scales = {}
    # Fixed margins, no constrained/tight layout: those measure every text's extent (seconds a figure).
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.12, top=0.86, wspace=0.2)
    log_x = _spans_decades([r.get("s_per_frame") for r in rows])   # one x scale for both panels
    for ax, key, title in ((axes[0], "cd_x1e3_vs_gt", "against the ground truth (tracked meshes)"),
                           (axes[1], "cd_x1e3_vs_finest", "against the finest setting")):
        pts = [r for r in rows if r.get(key) is not None and r.get("s_per_frame") and not (key.endswith("finest") and r.get("finest"))]
        ys = [r[key] for r in pts]
        dxs = sorted({r["dx"] for r in pts})
        cmap = plt.get_cmap("viridis")
        for i, dx in enumerate(dxs):
            sel = [r for r in pts if r["dx"] == dx]
            ax.plot([r["s_per_frame"] for r in sel], [r[key] for r in sel], "o-",
                    color=cmap(i / max(len(dxs) - 1, 1)), label=f"dx = {dx * 100:g} cm", ms=6)
        for r in pts:
            ax.annotate(f"{r['substeps']}", (r["s_per_frame"], r[key]), textcoords="offset points",
                        xytext=(5, 4), fontsize=8, color="#444")
        for r in pts:
            if r.get("default"):
                ax.plot([r["s_per_frame"]], [r[key]], marker="*", ms=18, mfc="none", mec="crimson", mew=2,
                        ls="none", label=f"default (dx {r['dx'] * 100:g} cm, {r['substeps']} substeps)")
        if log_x:
            ax.set_xscale("log")
            _plain_log_ticks(ax.xaxis)
        if _spans_decades(ys) and all(y > 0 for y in ys):
            ax.set_yscale("log")
            _plain_log_ticks(ax.yaxis)
        ax.set_xlabel("wall time per simulated frame [s]")
        ax.set_ylabel("CD×10³ [10⁻³ m²]")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        if pts:
            ax.legend(fontsize=8)
        scales[key] = (ax.get_xscale(), ax.get_yscale())
    fig.suptitle(f"speed against error — {data.get('motion')}, first {data.get('frames')} frames, "
                 f"device {data.get('device')} (labels: substeps requested)", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return scales


def plot_stage_times(stages: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in stages if r["wall_s"] is not None]
    height = 0.32 * len(rows) + 1.2
    fig, ax = plt.subplots(figsize=(8, height))
    fig.subplots_adjust(left=0.22, right=0.97, bottom=0.7 / height, top=1 - 0.45 / height)
    ax.barh([r["task"] for r in rows][::-1], [r["wall_s"] for r in rows][::-1], color="#4c72b0")
    if _spans_decades([r["wall_s"] for r in rows]):
        ax.set_xscale("log")
        _plain_log_ticks(ax.xaxis)
    ax.set_xlabel("wall time [s]")
    ax.set_title("per-stage wall time of the build", fontsize=10)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_overlay(sim, tracked, body, faces, frames, frame_numbers, path: Path, motion: str) -> None:
    """Simulated (orange) over tracked (black) garment, front (X-Y) and side (Z-Y) projections."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, len(frames), figsize=(2.6 * len(frames), 6.0), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.12, top=0.92, wspace=0.45, hspace=0.3)
    for j, i in enumerate(frames):
        for row, (a, label) in enumerate(((0, "X"), (2, "Z"))):
            ax = axes[row, j]
            if body is not None:
                b = body[i][:: max(1, len(body[i]) // 3000)]
                ax.scatter(b[:, a], b[:, 1], s=0.3, c="#bbbbbb", lw=0)
            ax.triplot(sim[i][:, a], sim[i][:, 1], faces, color="tab:orange", lw=0.6, alpha=0.9)
            ax.triplot(tracked[i][:, a], tracked[i][:, 1], faces, color="black", lw=0.3, alpha=0.6)
            ax.set_aspect("equal")
            ax.set_xlabel(f"{label} [m]", fontsize=8)
            ax.set_ylabel("Y [m]", fontsize=8)
            ax.tick_params(labelsize=7)
            if row == 0:
                ax.set_title(f"frame {frame_numbers[j]}", fontsize=9)
    from matplotlib.lines import Line2D

    fig.legend([Line2D([], [], color="tab:orange"), Line2D([], [], color="black")],
               ["simulated (ours)", "ground truth (tracked)"], loc="lower center", ncol=2, fontsize=8)
    fig.suptitle(f"garment overlay — {motion} (front: X-Y, side: Z-Y)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _evenly(n: int, k: int) -> list[int]:
    if n <= k:
        return list(range(n))
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})


def collect_filmstrips(inputs: dict, out: Path) -> list[dict]:
    """(f) rendered frames copied beside the page, per motion (turntable camera first)."""
    strips = []
    for motion, folder in sorted(_fanned(inputs, "render").items()):
        rep = _read_json(folder / "render.json")
        if rep is None:
            continue
        cams = rep.get("cameras") or []
        cam = "turntable" if "turntable" in cams else (cams[0] if cams else None)
        frames = rep.get("frames") or []
        if cam is None:
            continue
        images = []
        for idx in _evenly(len(frames), FILMSTRIP_FRAMES):
            f = int(frames[idx])
            src = folder / "frames" / cam / f"{f:05d}.png"
            if not src.exists():
                continue
            dst = Path("img") / f"film_{_slug(motion)}_{_slug(cam)}_{f:05d}.png"
            (out / dst).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, out / dst)
            images.append({"frame": f, "src": dst.as_posix()})
        timing = (_read_json(folder / "avatarbake.provenance.json") or {}).get("info", {})
        strips.append({"motion": motion, "camera": cam, "images": images,
                       "ms_per_render": _num(timing.get("ms_per_render")), "width": rep.get("width"),
                       "height": rep.get("height"), "video": rep.get("video")})
    return strips


def _slug(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in str(s))


def collect_overlays(inputs: dict, out: Path) -> list[dict]:
    """(f) simulated vs tracked garment for the capture motions that have both."""
    import numpy as np

    if "ingest" not in inputs:
        return []
    sims = _fanned(inputs, "simulate")
    if not sims:
        return []
    from stages.ingest import load_ingested
    from stages.motion import source_kind

    cap = None
    overlays = []
    for motion, folder in sorted(sims.items()):
        prov = _read_json(folder / PROVENANCE) or {}
        source = (prov.get("motion") or {}).get("source", "")
        try:
            kind, clip = source_kind(source)
        except Exception:
            continue
        if kind != "capture" or not (folder / "garment.npz").exists():
            continue
        cap = cap or load_ingested(Path(inputs["ingest"]))
        with np.load(folder / "garment.npz", allow_pickle=False) as data:
            sim = data["positions"].astype(np.float64)
            body = data["body_vertices"].astype(np.float64) if "body_vertices" in data.files else None
            start = int(data["frame_start"]) if "frame_start" in data.files else None
        window = cap.clip_slice(clip)
        tracked = cap["garment_frames"][window][: len(sim)]
        n = min(len(sim), len(tracked))
        if n == 0:
            continue
        first = int(cap["frame_range"][0]) + window.start if start is None else start
        picks = _evenly(n, OVERLAY_FRAMES)
        dst = Path("img") / f"overlay_{_slug(motion)}.png"
        (out / dst).parent.mkdir(parents=True, exist_ok=True)
        plot_overlay(sim, tracked, body, np.asarray(cap["garment_faces"]), picks, [first + i for i in picks],
                     out / dst, motion)
        overlays.append({"motion": motion, "src": dst.as_posix(), "frames": [first + i for i in picks]})
    return overlays


def collect(inputs: dict, out: Path) -> dict:
    inputs = {k: Path(v) for k, v in inputs.items()}
    out.mkdir(parents=True, exist_ok=True)
    (out / "img").mkdir(exist_ok=True)
    report: dict[str, Any] = {"published": PUBLISHED}
    report["accuracy"] = collect_accuracy(inputs)
    for motion, entry in report["accuracy"].items():
        if entry.get("curves"):
            name = f"img/cd_curves_{_slug(motion)}.png"
            plot_cd_curves(entry["curves"], out / name, motion)
            entry["curves_plot"] = name
    report["stress"] = collect_stress(inputs)
    se = _read_json(inputs["speed_error"] / "speed_error.json") if "speed_error" in inputs else None
    if se is not None:
        scales = plot_speed_error(se, out / "img" / "speed_error.png")
        se = dict(se, plot="img/speed_error.png", plot_scales={k: {"x": v[0], "y": v[1]} for k, v in scales.items()})
    report["speed_error"] = se
    report["stages"] = collect_stages(inputs)
    if report["stages"]:
        plot_stage_times(report["stages"], out / "img" / "stage_times.png")
    report["stage_times_plot"] = "img/stage_times.png" if report["stages"] else None
    report["peer"] = _read_json(inputs["peer"] / "peer.json") if "peer" in inputs else None
    report["fit"] = collect_fit(inputs)
    report["filmstrips"] = collect_filmstrips(inputs, out)
    report["overlays"] = collect_overlays(inputs, out)
    expected = ["eval_physics", "eval_appearance", "stress", "speed_error", "peer", "fit_physics",
                "render", "simulate"]
    present = {k.split("[")[0] for k in inputs}
    report["missing"] = [s for s in expected if s not in present]
    return report


# ---- HTML ------------------------------------------------------------------------------


def fmt(v, digits: int = 4) -> str:
    """How a number is shown (the browser test parses it back): 4 significant digits."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}g}"


def _cell(v, key: str | None, digits: int = 4) -> str:
    attr = f' data-key="{html.escape(key)}"' if key else ""
    return f"<td class=\"num\"{attr}>{html.escape(fmt(v, digits))}</td>"


def _text(v) -> str:
    return f"<td>{html.escape('—' if v is None else str(v))}</td>"


def _table(headers: list[str], rows: list[str], cls: str = "") -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    return f"<table class=\"{cls}\"><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _missing(what: str) -> str:
    return f"<p class=\"missing\">{html.escape(what)}</p>"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px auto;max-width:1180px;
color:#222;padding:0 16px;line-height:1.4}
h1{font-size:1.6em;margin-bottom:0}h2{border-bottom:2px solid #ddd;padding-bottom:4px;margin-top:2em}
h3{font-size:1.05em;margin-bottom:4px}
table{border-collapse:collapse;margin:8px 0 16px;font-size:0.92em}
th,td{border:1px solid #ddd;padding:4px 9px;text-align:left}th{background:#f3f5f8}
td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.default td{background:#fff4e0;font-weight:600}
.ok{color:#1a7f37;font-weight:600}.fail{color:#c62828;font-weight:600}
.missing{color:#888;font-style:italic}.note{color:#555;font-size:0.9em}
.published{background:#fafafa;border:1px dashed #bbb;padding:8px 12px;margin:10px 0}
.published caption,.published h3{color:#666}
.strip{display:flex;gap:6px;flex-wrap:wrap;background:#7f7f7f;padding:6px;border-radius:4px}
.strip figure{margin:0;text-align:center;color:#fff;font-size:0.8em}
.strip img{display:block;width:150px;height:auto;image-rendering:pixelated;background:#808080}
img.plot{max-width:100%;border:1px solid #eee}
.big{font-size:1.4em;font-weight:700}
.grid2{display:grid;grid-template-columns:1fr 1fr;gap:16px}
"""


def render_html(report: dict, title: str = "avatarbake report") -> str:
    parts = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    if report.get("missing"):
        parts.append(f"<p class=\"note\">Not part of this build (sections left empty): "
                     f"{html.escape(', '.join(report['missing']))}.</p>")
    parts.append(_section_accuracy(report))
    parts.append(_section_stress(report))
    parts.append(_section_speed(report))
    parts.append(_section_stages(report))
    parts.append(_section_peer(report))
    parts.append(_section_frames(report))
    parts.append(_section_fit(report))
    parts.append("<p class=\"note\">Every figure on this page is read from a file the build produced "
                 "(report.json beside this page), except the boxes labelled "
                 f"“{html.escape(PUBLISHED['label'])}”.</p></body></html>")
    return "\n".join(parts)


def _published_accuracy() -> str:
    rows = []
    for i, r in enumerate(PUBLISHED["accuracy"]):
        k = f"published.accuracy.{i}"
        rows.append(f"<tr>{_text(r['dataset'])}{_text(r['method'])}{_cell(r['cd_x1e3'], k + '.cd_x1e3')}"
                    f"{_cell(r['fscore'], k + '.fscore')}{_cell(r['psnr'], k + '.psnr')}{_cell(r['ssim'], k + '.ssim')}</tr>")
    abl = []
    for i, r in enumerate(PUBLISHED["ablation"]):
        k = f"published.ablation.{i}"
        abl.append(f"<tr>{_text(r['config'])}{_cell(r['cd_x1e3'], k + '.cd_x1e3')}{_cell(r['psnr'], k + '.psnr')}</tr>")
    return (f"<div class=\"published\"><h3>{html.escape(PUBLISHED['label'])}</h3>"
            f"<p class=\"note\">{html.escape(PUBLISHED['source'])}. Not comparable number for number: "
            "other captures, real data.</p><div class=\"grid2\"><div>"
            + _table(["dataset", "method", "CD×10³ ↓", "F-score ↑", "PSNR [dB] ↑", "SSIM ↑"], rows)
            + "</div><div>" + _table(["ablation (ActorsHQ)", "CD×10³ ↓", "PSNR [dB] ↑"], abl) + "</div></div></div>")


def _section_accuracy(report: dict) -> str:
    out = ["<h2 id=\"accuracy\">(a) Accuracy on the test motion, with the ablations</h2>"]
    acc = report.get("accuracy") or {}
    if not acc:
        out.append(_missing("No eval_physics / eval_appearance output in this build."))
    for motion, entry in acc.items():
        rows = []
        for i, r in enumerate(entry["rows"]):
            k = f"accuracy.{motion}.rows.{i}"
            rows.append(f"<tr>{_text(r['config'])}{_text(r['what'])}{_cell(r['cd_x1e3'], k + '.cd_x1e3')}"
                        f"{_cell(r['fscore'], k + '.fscore')}{_cell(r['psnr'], k + '.psnr')}{_cell(r['ssim'], k + '.ssim')}</tr>")
        out.append(f"<h3>motion <code>{html.escape(motion)}</code></h3>")
        out.append(_table(["configuration", "what changes", "CD×10³ ↓", "F-score [%] ↑", "PSNR [dB] ↑", "SSIM ↑"], rows))
        notes = []
        if entry.get("geometry_frames") is not None:
            notes.append(f"geometry over {entry['geometry_frames']} frames, {entry.get('samples')} samples a mesh, "
                         "against the capture's tracked meshes (an independent simulator)")
        if entry.get("image_frames") is not None:
            notes.append(f"images over {entry['image_frames']} frames × {entry.get('cameras')} cameras (masked)")
        settings = entry.get("settings")
        if settings:
            notes.append(f"simulated at dx {settings.get('dx')} m, {settings.get('substeps')} substeps, on "
                         f"{settings.get('device')}, starting from {settings.get('start')}")
        if notes:
            out.append(f"<p class=\"note\">{html.escape('; '.join(notes))}. “—”: not measured for that row.</p>")
        if entry.get("curves_plot"):
            out.append(f"<img class=\"plot\" src=\"{entry['curves_plot']}\" alt=\"per-frame CD on {html.escape(motion)}\">")
    out.append(_published_accuracy())
    return "\n".join(out)


def _section_stress(report: dict) -> str:
    out = ["<h2 id=\"stress\">(b) Stability on the hard-case suite</h2>"]
    st = report.get("stress")
    if not st:
        return "\n".join(out + [_missing("No stress output in this build.")])
    out.append(f"<p>Simulation success rate: <span class=\"big\" data-key=\"stress.success_rate_pct\">"
               f"{html.escape(fmt(st['success_rate_pct']))}</span> % "
               f"(<span data-key=\"stress.n_ok\">{st['n_ok']}</span> of "
               f"<span data-key=\"stress.n_cases\">{st['n_cases']}</span> cases; scale "
               f"{html.escape(str(st.get('scale')))}, device {html.escape(str(st.get('device')))})</p>")
    rows = []
    for i, c in enumerate(st["cases"]):
        cls = "ok" if c["ok"] else "fail"
        rows.append(f"<tr>{_text(c['name'])}<td class=\"{cls}\" data-key=\"stress.cases.{i}.ok\">"
                    f"{'yes' if c['ok'] else 'no'}</td>{_cell(c['frames'], f'stress.cases.{i}.frames')}"
                    f"{_cell(c['failed_frame'], f'stress.cases.{i}.failed_frame')}{_text(c['reason'] or '')}</tr>")
    out.append(_table(["case", "succeeded", "frames", "failed frame", "reason"], rows))
    sim_rows = []
    for i, r in enumerate(PUBLISHED["simulation"]):
        k = f"published.simulation.{i}"
        sim_rows.append(f"<tr>{_text(r['method'])}{_cell(r['success_rate_pct'], k + '.success_rate_pct')}"
                        f"{_cell(r['s_per_frame'], k + '.s_per_frame')}</tr>")
    out.append(f"<div class=\"published\"><h3>{html.escape(PUBLISHED['label'])}</h3>"
               + _table(["method", "success rate [%]", "per-frame time [s]"], sim_rows) + "</div>")
    return "\n".join(out)


def _section_speed(report: dict) -> str:
    out = ["<h2 id=\"speed\">(c) Speed against error</h2>"]
    se = report.get("speed_error")
    if not se:
        return "\n".join(out + [_missing("No speed_error output in this build.")])
    out.append(f"<img class=\"plot\" src=\"{html.escape(se['plot'])}\" alt=\"speed against error plot\">")
    rows = []
    for i, r in enumerate(se["settings"]):
        k = f"speed_error.settings.{i}"
        cls = " class=\"default\"" if r.get("default") else ""
        taken = sorted(set(r.get("substeps_taken") or []))
        tag = " (default)" if r.get("default") else (" (finest)" if r.get("finest") else "")
        rows.append(f"<tr{cls}>{_cell(r['dx'], k + '.dx')}{_cell(r['substeps'], k + '.substeps')}"
                    f"{_text(', '.join(map(str, taken)) + tag)}{_cell(r['s_per_frame'], k + '.s_per_frame')}"
                    f"{_cell(r['cd_x1e3_vs_gt'], k + '.cd_x1e3_vs_gt')}{_cell(r['fscore_vs_gt'], k + '.fscore_vs_gt')}"
                    f"{_cell(r['cd_x1e3_vs_finest'], k + '.cd_x1e3_vs_finest')}"
                    f"<td class=\"{'ok' if r['success'] else 'fail'}\">{'yes' if r['success'] else 'no'}</td></tr>")
    out.append(_table(["dx [m]", "substeps requested", "substeps taken (CFL)", "time / frame [s]",
                       "CD×10³ vs GT", "F-score vs GT [%]", "CD×10³ vs finest", "success"], rows))
    out.append(f"<p class=\"note\">{html.escape(se.get('time', ''))}; motion {html.escape(str(se.get('motion')))}, "
               f"first {se.get('frames')} frames, {html.escape(str(se.get('metric_frames')))}; device "
               f"{html.escape(str(se.get('device')))} on {html.escape(str(se.get('host')))}; default from "
               f"{html.escape(str(se['default'].get('from')))}.</p>")
    return "\n".join(out)


def _section_peer(report: dict) -> str:
    out = ["<h2 id=\"peer\">(e) Peer simulator: Newton VBD, and our dense-grid mode</h2>"]
    peer = report.get("peer")
    if not peer:
        return "\n".join(out + [_missing("No peer output in this build.")])
    rows = []
    for i, r in enumerate(peer["rows"]):
        k = f"peer.rows.{i}"
        setting = (f"dx {r['dx']} m, {r['substeps']} substeps" if "dx" in r
                   else f"{r.get('substeps')} substeps × {r.get('iterations')} iterations")
        ok = r.get("ok")
        rows.append(f"<tr>{_text(r['label'])}{_text(setting)}{_cell(r.get('s_per_frame'), k + '.s_per_frame')}"
                    f"{_cell(r.get('cd_x1e3'), k + '.cd_x1e3')}{_cell(r.get('fscore'), k + '.fscore')}"
                    f"{_cell(r.get('grid_nodes'), k + '.grid_nodes' if r.get('grid_nodes') is not None else None)}"
                    f"<td class=\"{'ok' if ok else 'fail'}\">{'yes' if ok else 'no'}</td>{_text(r.get('reason') or r.get('timing_source') or '')}</tr>")
    out.append(_table(["simulator", "setting", "time / frame [s]", "CD×10³ vs GT ↓", "F-score [%] ↑",
                       "grid nodes", "ok", "note"], rows))
    out.append(f"<p class=\"note\">Motion {html.escape(str(peer.get('motion')))}, first {peer.get('frames')} frames; "
               f"{html.escape(str(peer.get('metric_frames')))}; {html.escape(str(peer.get('time')))}; device "
               f"{html.escape(str(peer.get('device')))}. Newton runs with its default material, not the "
               "capture's (which no stage reads).</p>")
    return "\n".join(out)


def _section_frames(report: dict) -> str:
    out = ["<h2 id=\"frames\">(f) Rendered frames and garment overlay</h2>"]
    strips = report.get("filmstrips") or []
    if not strips:
        out.append(_missing("No render output in this build."))
    for s in strips:
        figs = "".join(f"<figure><img src=\"{html.escape(im['src'])}\" alt=\"frame {im['frame']}\">"
                       f"<figcaption>frame {im['frame']}</figcaption></figure>" for im in s["images"])
        out.append(f"<h3>motion <code>{html.escape(s['motion'])}</code>, camera <code>{html.escape(s['camera'])}</code></h3>"
                   f"<div class=\"strip\">{figs}</div>")
    overlays = report.get("overlays") or []
    if not overlays:
        out.append(_missing("No simulated motion with tracked meshes to overlay."))
    for o in overlays:
        out.append(f"<h3>garment overlay, motion <code>{html.escape(o['motion'])}</code></h3>"
                   f"<img class=\"plot\" src=\"{html.escape(o['src'])}\" alt=\"garment overlay\">")
    return "\n".join(out)


def _section_stages(report: dict) -> str:
    out = ["<h2 id=\"stages\">(d) Build: per-stage wall time and device</h2>"]
    stages = report.get("stages") or []
    if not stages:
        return "\n".join(out + [_missing("No stage provenance found.")])
    rows = [f"<tr>{_text(r['task'])}{_cell(r['wall_s'], f'stages.{i}.wall_s')}{_text(r['device'])}"
            f"{_text(r.get('host'))}{_text((r.get('created') or '')[11:19] or None)}</tr>" for i, r in enumerate(stages)]
    out.append("<div class=\"grid2\"><div>" + _table(["task", "wall time [s]", "device", "host", "built (UTC)"], rows)
               + "</div><div>" + (f"<img class=\"plot\" src=\"{report['stage_times_plot']}\" alt=\"stage times\">"
                                  if report.get("stage_times_plot") else "") + "</div></div>")
    out.append("<p class=\"note\">From each stage's avatarbake.provenance.json (wall_s, info.device or its "
               "device parameter); “not recorded”: the stage records no device (host CPU work).</p>")
    return "\n".join(out)


def _section_fit(report: dict) -> str:
    fit = report.get("fit")
    if not fit or not fit.get("physics"):
        return ""
    rows = [f"<tr>{_text(k)}{_cell(v, f'fit.physics.{k}')}</tr>" for k, v in fit["physics"].items()
            if isinstance(v, (int, float))]
    rows.append(f"<tr>{_text('rms distance after fit [m]')}{_cell(fit.get('rms_m'), 'fit.rms_m')}</tr>")
    return ("<h2 id=\"fit\">Fitted physics</h2>" + _table(["parameter (SI)", "value"], rows)
            + f"<p class=\"note\">identifiable: {html.escape(str(fit.get('identifiable')))}</p>")


def build_report(inputs: dict, out: Path, title: str = "avatarbake report") -> dict:
    out = Path(out)
    report = collect(inputs, out)
    (out / "report.json").write_text(json.dumps(report, indent=2, default=float))
    (out / "index.html").write_text(render_html(report, title), encoding="utf-8")
    return report
