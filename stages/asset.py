"""Stage `asset`: asset.usda composing the body, garment, Gaussians and fitted physics layers.

No stage edits another's output: the fitted physics is an `over` layer (physics.usda from
fit_physics). A user's own opinions go in `overrides/asset.usda` beside the project file: a
layer builds never write, sublayered strongest when it exists (the asset and every shot see
it). An edit made in a published output instead stops the next build (pipeline/engine.py).
"""
from __future__ import annotations

from pipeline.stage import ProjectPath, Stage, StageOutput, register

OVERRIDES = "overrides/asset.usda"


@register
class Asset(Stage):
    name = "asset"
    version = 2
    outputs = ("asset.usda",)
    description = "asset.usda: sublayers physics over gaussians over garment over body"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest"), "rig": StageOutput("rig"),
                "garment": StageOutput("garment"), "fit": StageOutput("fit_physics"),
                "appearance": StageOutput("fit_appearance", optional=True),
                "overrides": ProjectPath(OVERRIDES, optional=True, own=True)}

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
            physics_path=ctx.input("fit") / "physics.usda", overrides_path=ctx.inputs.get("overrides"), fps=cap.fps,
            provenance=ctx.provenance, frame_range=(first, last))
        usd_io.assert_valid(path)
