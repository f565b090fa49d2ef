"""Stage `synth`: generate a capture — procedural mannequin, garment, motions — whose ground
truth comes from tools that are not ours: garment dynamics from Newton's VBD cloth solver,
images and masks from Blender Cycles (in its own venv, as a subprocess).

It is part of a project only when the project file has a `[synth]` table; `ingest` then reads
its output instead of `[capture] path`. The material the cloth was simulated with is written to
`truth/groundtruth.json` inside the capture, which no fitting stage reads.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, positive, register


@dataclass(frozen=True)
class SynthParams:
    seed: int = 0
    garment: str = field(default="skirt", metadata={"choices": ("skirt", "dress", "coat")})
    garment_resolution: float = field(default=0.72, metadata={"check": positive, "help": "1.0 = full size (skirt 2.9k vertices)"})
    variant: str = field(default="default", metadata={"choices": ("default", "interpenetrating")})
    train_motion: str = "walk"
    test_motion: str = "spin"
    frames_per_clip: int = field(default=40, metadata={"check": positive})
    fps: float = field(default=25.0, metadata={"check": positive})
    cameras: int = field(default=8, metadata={"check": positive})
    image_size: int = field(default=128, metadata={"check": positive})
    render_samples: int = field(default=16, metadata={"check": positive})
    settle_frames: int = field(default=10, metadata={"help": "frames the garment drapes on the still body before frame 0"})
    newton_substeps: int = field(default=30, metadata={"check": positive})
    newton_max_speed: float = field(default=6.0, metadata={"check": positive, "help": "fastest cloth speed [m/s] VBD's contact set-up must allow (a spin's hem reaches ~5 m/s)"})
    newton_iterations: int = field(default=10, metadata={"check": positive})
    device: str = "cpu"
    stretch_stiffness: float = field(default=2.0e3, metadata={"help": "Newton membrane stiffness [N/m] (ground truth)"})
    density: float = field(default=0.2, metadata={"help": "Newton per-area density [kg/m^2] (ground truth)"})
    clip_workers: int = field(default=1, metadata={"check": positive, "help": "clips simulated at once, each in its own process "
                                                                            "(Newton on the CPU runs a kernel on one core)"})
    body_meshes: bool = field(default=False, metadata={"help": "also write the posed body as body/<frame>.ply (the rig is always written; meshes ~10x the size)"})


def generate_capture(p: SynthParams, folder, progress=None) -> dict:
    """Write a capture to ``folder``; returns the ground-truth record."""
    import numpy as np

    from stages.capture import make_cameras, make_scene, write_capture
    from stages.capture.blender_render import render_with_blender

    scene = make_scene(garment=p.garment, clips=(("train", p.train_motion), ("test", p.test_motion)),
                       frames_per_clip=p.frames_per_clip, fps=p.fps, variant=p.variant,
                       garment_resolution=p.garment_resolution)
    garment, body = scene.garment, scene.body
    att = garment.attachment
    material = {"stretch_stiffness": p.stretch_stiffness, "area_stiffness": p.stretch_stiffness,
                "density": p.density}
    frames = np.zeros((len(scene.body_frames), len(garment.vertices), 3), np.float32)
    records = {}
    steps = len(scene.clips) + 1
    jobs = [(scene.body_frames[clip.start:clip.end + 1], body.faces, garment.vertices, garment.faces,
             att.vertex_ids, att.body_faces, att.barycentric, p.fps,
             dict(material=material, substeps=p.newton_substeps, device=p.device, iterations=p.newton_iterations,
                  max_speed=p.newton_max_speed, settle_frames=p.settle_frames, seed=p.seed))
            for clip in scene.clips]
    if p.clip_workers > 1 and len(jobs) > 1:
        import concurrent.futures
        import multiprocessing

        # spawned, not forked: a forked child would inherit this process's Warp state
        with concurrent.futures.ProcessPoolExecutor(max_workers=min(p.clip_workers, len(jobs)),
                                                    mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(_simulate_clip, job): i for i, job in enumerate(jobs)}
            for done, future in enumerate(concurrent.futures.as_completed(futures)):
                clip = scene.clips[futures[future]]
                positions, record = future.result()
                frames[clip.start:clip.end + 1] = positions
                records[clip.name] = record
                if progress:
                    progress(done + 1, steps, f"Newton clip {clip.name} done")
    else:
        for i, (clip, job) in enumerate(zip(scene.clips, jobs)):
            report = (lambda done, total, i=i, name=clip.name:
                      progress and progress(i, steps, f"Newton {name} frame {done}/{total}"))
            frames[clip.start:clip.end + 1], records[clip.name] = _simulate_clip(job, report)
    if progress:
        progress(len(scene.clips), steps, "Blender renders")
    cameras = make_cameras(n=p.cameras, width=p.image_size, height=p.image_size)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="avatarbake-render-") as tmp:
        render = render_with_blender(
            {"body_verts": scene.body_frames.astype(np.float32), "body_faces": body.faces, "body_uv": body.uv,
             "garment_verts": frames, "garment_faces": garment.faces, "garment_uv": garment.uv},
            [c.to_json() for c in cameras], tmp, samples=p.render_samples, seed=p.seed, denoise="off")
        frame_ids = range(len(frames))
        images = {c.name: [Path(tmp) / "images" / c.name / f"{f:06d}.png" for f in frame_ids] for c in cameras}
        masks = {c.name: [Path(tmp) / "masks" / c.name / f"{f:06d}.png" for f in frame_ids] for c in cameras}
        truth = {"generator": "avatarbake synth", "params": p.__dict__, "newton": records,
                 "note": "ground truth of the garment dynamics; fitting stages never read this file"}
        write_capture(folder, fps=p.fps, cameras=cameras, clips=scene.clips, garment_frames=frames,
                      garment_faces=garment.faces, garment_uv=garment.uv, attachment=att, images=images,
                      masks=masks, body_rig=scene.rig(), faces_in_every_frame=False,
                      body_frames=scene.body_frames.astype(np.float32) if p.body_meshes else None, body_faces=body.faces,
                      generator={"tool": "avatarbake synth", "seed": p.seed, "garment": p.garment},
                      extra_files={"truth/groundtruth.json": json.dumps(truth, indent=2, default=str)})
        truth["render_seconds"] = render.get("total_s") if isinstance(render, dict) else None
    return truth


def _simulate_clip(job, progress=None):
    """One clip's ground truth (run in a worker process where clip_workers > 1)."""
    from stages.capture.groundtruth_newton import simulate_ground_truth

    *args, kwargs = job
    result = simulate_ground_truth(*args, progress=progress, **kwargs)
    return result.positions, result.record()


@register
class Synth(Stage):
    name = "synth"
    version = 2
    Params = SynthParams
    outputs = ("capture/capture.json",)
    description = "generate a capture: mannequin + garment, Newton VBD ground truth, Blender Cycles images"

    @classmethod
    def enabled(cls, project):
        return project.has_table("synth")

    def run(self, ctx):
        from stages.capture.blender_render import BlenderRenderError

        try:
            truth = generate_capture(ctx.params, ctx.out / "capture", ctx.progress)
        except BlenderRenderError as exc:
            raise StageError(f"Blender render failed: {exc}") from None
        ctx.record(device=ctx.params.device, garment=ctx.params.garment,
                   frames=2 * ctx.params.frames_per_clip, render_s=truth.get("render_seconds"))
