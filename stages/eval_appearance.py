"""Stage `eval_appearance`: PSNR / SSIM of the rendered test motion against the capture's
held-out images, over ALL capture cameras and all rendered frames of the test clip, with and
without quasi-shadowing.

Both sides are "masked images": the capture image times its mask, and the render's
premultiplied colour (its own alpha), each over black. PSNR is computed per image over the
whole frame and averaged; SSIM (11×11 Gaussian window, σ 1.5) likewise. `psnr_fg` adds the
PSNR over the capture mask's pixels only (the background-free figure).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, register

REPORT = "eval_appearance.json"


@dataclass(frozen=True)
class EvalAppearanceParams:
    motion: str = field(default="", metadata={"help": "the [[motion]] to evaluate (default: the one whose source is capture:test, else 'test')"})


@register
class EvalAppearance(Stage):
    name = "eval_appearance"
    version = 1
    Params = EvalAppearanceParams
    outputs = (REPORT,)
    description = "test-motion PSNR/SSIM over all cameras, with and without quasi-shadowing"

    @classmethod
    def needs(cls, params, project):
        return {"render": StageOutput("render"), "ingest": StageOutput("ingest")}

    def run(self, ctx):
        import numpy as np

        from solver.gaussians.losses import psnr, ssim
        from stages.ingest import load_ingested
        from stages.render import read_rgba_premultiplied

        cap = load_ingested(ctx.input("ingest"))
        cap.require_cameras("eval_appearance")
        renders = {k[len("render["):-1]: v for k, v in ctx.inputs.items() if k.startswith("render[")}
        motion = ctx.params.motion
        if not motion:
            # The motion whose render provenance says its source is capture:test.
            for name, folder in renders.items():
                prov = folder / "avatarbake.provenance.json"
                if prov.exists() and json.loads(prov.read_text()).get("motion", {}).get("source") == "capture:test":
                    motion = name
            motion = motion or "test"
        if motion not in renders:
            raise StageError(f"[eval_appearance] motion {motion!r} has no render (have {sorted(renders)})")
        folder = renders[motion]
        report_in = json.loads((folder / "render.json").read_text())
        prov = folder / "avatarbake.provenance.json"
        source = json.loads(prov.read_text()).get("motion", {}).get("source", "capture:test") if prov.exists() else "capture:test"
        kind, _, clip = source.partition(":")
        if kind != "capture":
            raise StageError(f"motion {motion!r} (source {source!r}) has no held-out capture images")
        window = cap.clip_slice(clip)
        first = int(cap["frame_range"][0])
        names = [str(n) for n in cap["camera_names"]]
        frames = [f for f in report_in["frames"] if window.start <= f - first < window.stop]
        if not frames:
            raise StageError(f"render of {motion!r} has no frames of clip {clip!r}")
        missing = [n for n in names if n not in report_in["cameras"]]
        if missing:
            raise StageError(f"render of {motion!r} lacks capture cameras {missing}: evaluate over all of them")
        data = cap.images()
        images, masks = data["images"], data.get("masks")
        results = {}
        variants = [("", "frames")] + ([("_no_shadow", "no_shadow")] if report_in.get("no_shadow") else [])
        total = len(variants) * len(names) * len(frames)
        done = 0
        for suffix, sub in variants:
            ps, ss, fg = [], [], []
            for ci, name in enumerate(names):
                for f in frames:
                    pred, _ = read_rgba_premultiplied(folder / sub / name / f"{f:05d}.png")
                    gt = images[ci, f - first].astype(np.float64) / 255.0
                    m = masks[ci, f - first] if masks is not None else np.ones(gt.shape[:2], bool)
                    gt = gt * m[..., None]
                    ps.append(psnr(pred, gt))
                    ss.append(ssim(pred, gt))
                    if m.any():
                        fg.append(psnr(pred, gt, m))
                    done += 1
                    ctx.progress(done, total, f"{sub} {name} {f}")
            results["psnr" + suffix] = float(np.mean(ps))
            results["ssim" + suffix] = float(np.mean(ss))
            results["psnr_fg" + suffix] = float(np.mean(fg)) if fg else None
        if "psnr_no_shadow" not in results:
            results.update(psnr_no_shadow=None, ssim_no_shadow=None, psnr_fg_no_shadow=None)
        results.update(cameras=len(names), frames=len(frames), motion=motion, clip=clip,
                       width=int(images.shape[3]), height=int(images.shape[2]))
        (ctx.out / REPORT).write_text(json.dumps(results, indent=2))
        ctx.record(psnr=round(results["psnr"], 3), ssim=round(results["ssim"], 4))
