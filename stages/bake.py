"""Stage `bake[motion]`: the simulated garment as time-sampled USD over the asset.

Publishes `bake/<motion>/cache.usdc` (garment points, normals, velocities, extent per frame,
and the motion's skeleton animation) and `bake/<motion>/shot.usda` (the cache sublayered over
asset.usda, with fps and start/end time codes).
"""
from __future__ import annotations

from pipeline.stage import Stage, StageOutput, register


@register
class Bake(Stage):
    name = "bake"
    version = 1
    fan_out = "motion"
    outputs = ("cache.usdc", "shot.usda")
    description = "bake/<motion>/cache.usdc + shot.usda"

    @classmethod
    def needs(cls, params, project, motion=None):
        return {"ingest": StageOutput("ingest"), "asset": StageOutput("asset"),
                "simulate": StageOutput("simulate", same_motion=True)}

    def run(self, ctx):
        import numpy as np

        import usd_io
        from solver.mesh_normals import vertex_normals_sequence
        from stages.ingest import load_ingested

        cap = load_ingested(ctx.input("ingest"))
        with np.load(ctx.input("simulate") / "garment.npz", allow_pickle=False) as sim:
            points, velocities = sim["positions"], sim["velocities"]
            body, local = sim["body_vertices"], sim["local_transforms"]
            start, fps = int(sim["frame_start"]), float(sim["fps"])
        faces = cap["garment_faces"]
        normals = vertex_normals_sequence(points, faces)
        rig = local.size > 0
        usd_io.write_bake(
            ctx.out, asset_path=ctx.input("asset") / "asset.usda", fps=fps,
            garment_points=points, garment_velocities=velocities, garment_normals=normals,
            garment_faces=faces, body_joint_local_transforms=local if rig else None,
            body_vertices=None if rig else body, start_time_code=float(start),
            provenance=ctx.provenance)
        usd_io.assert_valid(ctx.out / "shot.usda", shot_range=(float(start), float(start + len(points) - 1)))
        ctx.record(frames=int(len(points)), vertices=int(points.shape[1]))
