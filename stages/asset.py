"""Stage `asset`: asset.usda composing the body, garment, Gaussians and fitted physics layers.

No stage edits another's output: the fitted physics is an `over` layer (physics.usda from
fit_physics) sublayered strongest, so a user can still edit values in asset.usda.
"""
from __future__ import annotations

from pipeline.stage import Stage, StageOutput, register


@register
class Asset(Stage):
    name = "asset"
    version = 1
    outputs = ("asset.usda",)
    description = "asset.usda: sublayers physics over gaussians over garment over body"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "rig": StageOutput("rig"),
                "garment": StageOutput("garment"), "fit": StageOutput("fit_physics"),
                "appearance": StageOutput("fit_appearance", optional=True)}

    def run(self, ctx):
        import usd_io
        from stages.ingest import load_ingested

        cap = load_ingested(ctx.input("ingest"))
        gaussians = ctx.inputs.get("appearance")
        first, last = (float(v) for v in cap["frame_range"])
        path = usd_io.write_asset(
            ctx.out / "asset.usda", body_path=ctx.input("rig") / "body.usdc",
            garment_path=ctx.input("garment") / "garment.usdc",
            gaussians_path=None if gaussians is None else gaussians / "gaussians.usdc",
            physics_path=ctx.input("fit") / "physics.usda", fps=cap.fps,
            provenance=ctx.provenance, frame_range=(first, last))
        usd_io.assert_valid(path)
