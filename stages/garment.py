"""Stage `garment`: the garment mesh as USD with its default physical attributes.

The rest shape is the first tracked frame of the training clip; the physics values are the
solver's defaults (the `fit_physics` stage layers fitted values over them).
"""
from __future__ import annotations

from dataclasses import dataclass

from pipeline.stage import Stage, StageOutput, register


@dataclass(frozen=True)
class GarmentParams:
    train_clip: str = "train"


def material_to_physics(material) -> dict:
    """GarmentMaterial (solver) -> GarmentPhysicsAPI values (USD), both SI."""
    return {
        "youngsModulus": material.youngs_modulus,
        "poissonsRatio": material.poissons_ratio,
        "density": material.density,
        "shearStiffness": material.shear_stiffness,
        "normalStiffness": material.normal_stiffness,
        "frictionAngle": material.friction_angle,
        "restShapeAlpha": material.rest_shape_alpha,
        "thickness": material.thickness,
    }


def physics_to_material(physics: dict, body_friction: float | None = None, **overrides):
    from solver.mpm import GarmentMaterial

    material = GarmentMaterial(
        youngs_modulus=physics["youngsModulus"], poissons_ratio=physics["poissonsRatio"],
        density=physics["density"], shear_stiffness=physics["shearStiffness"],
        normal_stiffness=physics["normalStiffness"], friction_angle=physics["frictionAngle"],
        rest_shape_alpha=physics["restShapeAlpha"], thickness=physics["thickness"])
    if body_friction is not None:
        overrides["body_friction"] = body_friction
    return material.replace(**overrides) if overrides else material


@register
class Garment(Stage):
    name = "garment"
    version = 1
    Params = GarmentParams
    outputs = ("garment.usdc",)
    description = "garment.usdc: mesh, UVs, attachment subset, default GarmentPhysicsAPI"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest")}

    def run(self, ctx):
        import usd_io
        from solver.mpm import GarmentMaterial
        from stages.ingest import load_ingested

        cap = load_ingested(ctx.input("ingest"))
        first = cap.clip_slice(ctx.params.train_clip).start
        rest = cap["garment_frames"][first]
        material = GarmentMaterial()
        usd_io.write_garment(
            ctx.out / "garment.usdc", rest_points=rest, faces=cap["garment_faces"],
            attachment_vertex_ids=cap["attach_vertex_ids"],
            attachment_body_face_ids=cap["attach_body_faces"],
            attachment_barycentrics=cap["attach_barycentric"], fps=cap.fps,
            provenance=ctx.provenance, uv=cap.get("garment_uv"),
            physics=material_to_physics(material), body_friction=material.body_friction)
        usd_io.assert_valid(ctx.out / "garment.usdc")
        ctx.record(vertices=int(len(rest)), faces=int(len(cap["garment_faces"])))
