"""Stage `bake[motion]`: the simulated garment and the fitted Gaussians as time-sampled USD over
the asset.

Publishes `bake/<motion>/cache.usdc` (garment points, normals, velocities, extent per frame;
the motion's skeleton animation or body points; per frame the `positions`, `orientations`,
`scales` and `extent` of the asset's two ParticleField3DGaussianSplat prims: garment splats
follow the simulated garment, body splats the posed body, through the same binding the render
stage poses them with) and `bake/<motion>/shot.usda` (the cache sublayered over asset.usda,
with fps and start/end time codes). Long shots put the time samples into value clips
(`bake/<motion>/clips/cache.NNNN.usdc` + `manifest.usda`, cache.usdc their anchor); see
`clip_frames`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.stage import Stage, StageOutput, register

# clip_frames = 0 (automatic): shots up to AUTO_CLIP_THRESHOLD frames are one cache.usdc,
# longer ones value clips of AUTO_CLIP_FRAMES frames (one clip ~ 10 s at 25 fps).
AUTO_CLIP_THRESHOLD = 1000
AUTO_CLIP_FRAMES = 250


def _non_negative(value) -> str | None:
    return None if value >= 0 else "must be >= 0"


@dataclass(frozen=True)
class BakeParams:
    clip_frames: int = field(default=0, metadata={"check": _non_negative, "help": (
        "frames per value-clip layer (bake/<motion>/clips/cache.NNNN.usdc, cache.usdc their anchor) "
        f"for shots longer than that; 0 = automatic: one cache.usdc up to {AUTO_CLIP_THRESHOLD} frames, "
        f"clips of {AUTO_CLIP_FRAMES} frames beyond; a value >= the shot's frame count writes one file")})
    splats: bool = field(default=True, metadata={"help": (
        "time-sample the asset's Gaussian splats (positions/orientations/scales/extent) on the "
        "motion; off: they stay where fit_appearance left them")})
    device: str = field(default="cpu", metadata={"help": "where the Gaussians are posed per frame: 'cpu' or 'cuda[:N]'"})


def effective_clip_frames(frame_count: int, clip_frames: int) -> int:
    """The clip length handed to usd_io.write_bake for a shot of `frame_count` frames (0 = one file)."""
    if clip_frames == 0:
        return AUTO_CLIP_FRAMES if frame_count > AUTO_CLIP_THRESHOLD else 0
    return clip_frames if frame_count > clip_frames else 0


def splat_frames(model, cap, body, garment, num_body_faces: int, device: str = "cpu") -> dict:
    """{"body", "garment": usd_io.SplatFrames} of the fitted Gaussians posed on every frame of
    body (N,Vb,3) and garment (N,Vg,3) by `render.posed_gaussians` (the code path render uses).

    Split and ordered as `fit_appearance.splat_sets` writes gaussians.usdc (parent face below
    `num_body_faces`: body, else garment; original order kept), so sample i of the bake is
    Gaussian i of the asset's prim. Orientations are unit (w, x, y, z), scales linear (exp of
    the bound log scales), as the asset stores them."""
    import numpy as np

    import usd_io
    from stages.render import posed_gaussians

    ids = np.asarray(model.params["face_ids"], np.int64)
    rows = {name: np.flatnonzero(sel) for name, sel in (("body", ids < num_body_faces), ("garment", ids >= num_body_faces))}
    frames = len(garment)
    out = {name: tuple(np.empty((frames, len(index), width), np.float32) for width in (3, 4, 3))
           for name, index in rows.items() if len(index)}
    bound = model.bound(device)
    for i in range(frames):
        _, _, g = posed_gaussians(model, cap, body[i], garment[i], device, shadow=False, bound=bound)
        means, quats, log_scales = g.means.numpy(), g.quats.numpy(), g.log_scales.numpy()
        for name, (positions, orientations, scales) in out.items():
            np.take(means, rows[name], axis=0, out=positions[i])
            np.take(quats, rows[name], axis=0, out=orientations[i])
            np.take(log_scales, rows[name], axis=0, out=scales[i])
    for positions, orientations, scales in out.values():  # whole arrays at once: unit quaternions, linear scales
        orientations /= np.sqrt(np.einsum("fsk,fsk->fs", orientations, orientations))[..., None]
        np.exp(scales, out=scales)
    return {name: usd_io.SplatFrames(*arrays) for name, arrays in out.items()}


def bake_motion(out, *, asset_path, cap, sim, appearance=None, clip_frames: int = 0, device: str = "cpu",
                provenance=None) -> dict:
    """Write out/cache.usdc (+ clips) and out/shot.usda for one simulated motion; returns a summary.

    cap: the ingested capture (or a mapping with `garment_faces`, `body_faces`, `garment_frames`);
    sim: the simulate output's arrays (`positions`, `velocities`, `body_vertices`,
    `local_transforms`, `frame_start`, `fps`); appearance: (model, arrays) from
    `fit_appearance.load_appearance` (arrays: `num_body_vertices`, `num_body_faces`), or None
    for a bake without splat samples."""
    import numpy as np

    import usd_io
    from solver.mesh_normals import vertex_normals_sequence
    from stages.render import check_motion_matches_fit

    points, velocities = sim["positions"], sim["velocities"]
    body, local = sim["body_vertices"], sim["local_transforms"]
    start, fps = int(sim["frame_start"]), float(sim["fps"])
    faces = cap["garment_faces"]
    normals = vertex_normals_sequence(points, faces)
    rig = local.size > 0
    splats = None
    if appearance is not None:
        model, arrays = appearance
        check_motion_matches_fit(arrays, cap, body, points)
        splats = splat_frames(model, cap, np.asarray(body, np.float64), np.asarray(points, np.float64),
                              int(arrays["num_body_faces"]), device)
    clips = effective_clip_frames(len(points), int(clip_frames))
    cache, shot = usd_io.write_bake(
        out, asset_path=asset_path, fps=fps,
        garment_points=points, garment_velocities=velocities, garment_normals=normals,
        garment_faces=faces, splats=splats, body_joint_local_transforms=local if rig else None,
        body_vertices=None if rig else body, start_time_code=float(start),
        provenance=provenance, clip_frames=clips)
    return {"cache": cache, "shot": shot, "frames": int(len(points)), "vertices": int(points.shape[1]),
            "shot_range": (float(start), float(start + len(points) - 1)),
            "splats": {name: int(s.positions.shape[1]) for name, s in (splats or {}).items()},
            "clip_frames": clips,
            "clips": len(usd_io.clip_ranges(len(points), clips)) if clips else 0}


@register
class Bake(Stage):
    name = "bake"
    version = 2
    Params = BakeParams
    fan_out = "motion"
    outputs = ("cache.usdc", "shot.usda")
    description = "bake/<motion>/cache.usdc (+ value clips) + shot.usda: garment, body and splats per frame"

    @classmethod
    def needs(cls, params, project, motion=None):
        needs = {"ingest": StageOutput("ingest"), "asset": StageOutput("asset"),
                 "simulate": StageOutput("simulate", same_motion=True)}
        if params.splats:  # optional like the asset's: no fit, no splats in the asset or the bake
            needs["fit"] = StageOutput("fit_appearance", optional=True)
        return needs

    def run(self, ctx):
        import numpy as np
        import warp as wp

        import usd_io
        from stages.fit_appearance import load_appearance
        from stages.ingest import load_ingested

        wp.config.quiet = True
        wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
        p = ctx.params
        cap = load_ingested(ctx.input("ingest"))
        with np.load(ctx.input("simulate") / "garment.npz", allow_pickle=False) as data:
            sim = {k: data[k] for k in ("positions", "velocities", "body_vertices", "local_transforms", "frame_start", "fps")}
        fit = ctx.inputs.get("fit")
        appearance = None
        if fit is not None:
            model, _, arrays = load_appearance(fit)
            appearance = (model, arrays)
        summary = bake_motion(ctx.out, asset_path=ctx.input("asset") / "asset.usda", cap=cap, sim=sim,
                              appearance=appearance, clip_frames=p.clip_frames, device=p.device,
                              provenance=ctx.provenance)
        usd_io.assert_valid(summary["shot"], shot_range=summary["shot_range"])
        for layer in sorted((ctx.out / usd_io.CLIP_FOLDER).glob("*.usd?")):  # each clip layer on its own too
            usd_io.assert_valid(layer)
        ctx.record(frames=summary["frames"], vertices=summary["vertices"], splats=summary["splats"],
                   clips=summary["clips"])
