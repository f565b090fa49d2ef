"""Stage `rig`: the body as USD — a UsdSkel rig, or a time-sampled mesh without a rig."""
from __future__ import annotations

from pipeline.stage import Stage, StageOutput, register


@register
class Rig(Stage):
    name = "rig"
    version = 1
    outputs = ("body.usdc",)
    description = "body.usdc: SkelRoot/Skeleton/SkelAnimation + skinned mesh (or mesh sequence)"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest")}

    def run(self, ctx):
        import usd_io
        from stages.ingest import load_ingested

        cap = load_ingested(ctx.input("ingest"))
        start = float(cap["frame_range"][0])
        if "rig_rest_vertices" in cap.arrays:
            usd_io.write_body_rig(
                ctx.out / "body.usdc",
                rest_vertices=cap["rig_rest_vertices"], faces=cap["rig_faces"],
                joint_names=[str(n) for n in cap["rig_joint_names"]], parents=cap["rig_parents"],
                bind_transforms=cap["rig_bind_transforms"], skin_indices=cap["rig_skin_indices"],
                skin_weights=cap["rig_skin_weights"], joint_local_transforms=cap["rig_local_transforms"],
                fps=cap.fps, provenance=ctx.provenance, uv=cap.get("rig_uv"), start_time_code=start)
            ctx.record(body="rig", joints=int(len(cap["rig_parents"])))
        else:
            usd_io.write_body_mesh_sequence(
                ctx.out / "body.usdc", vertices=cap["body_frames"], faces=cap["body_faces"],
                fps=cap.fps, provenance=ctx.provenance, start_time_code=start)
            ctx.record(body="meshes")
        usd_io.assert_valid(ctx.out / "body.usdc")
