"""garment.usdc (the garment mesh, its rest shape, attachment and default physics) and
physics.usda (an `over` carrying fitted GarmentPhysicsAPI values).

Garment prim (/Avatar/Garment, a Mesh):
  points                          the garment as captured (default: the rest shape)
  normals (vertex)                unit vertex normals of `points`
  primvars:st                     UVs
  primvars:restPoints (vertex)    rest shape for simulation, before restShapeAlpha scaling
  primvars:attachment:bodyFaceIndex (vertex, int)      body triangle each vertex rides on, -1 = free
  primvars:attachment:bodyBarycentric (vertex, float3) barycentric coordinates on that triangle
  attachment                      GeomSubset (elementType point, family "attachment") = attached ids
  garmentPhysics:*                GarmentPhysicsAPI (schemas/schema.usda documents units)
  material:binding:physics        -> /Avatar/Materials/GarmentPhysicsMaterial (UsdPhysics.MaterialAPI:
                                  density = garment density, static/dynamic friction = body friction)
"""
from __future__ import annotations

import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdPhysics, UsdShade

from . import _vt
from ._common import (
    UsdInputError,
    as_finite,
    author_mesh_topology,
    author_uv,
    define_root,
    over_root,
    triangle_faces,
    vertex_normals,
)
from ._layers import new_stage, save_stage_atomically
from ._plugin import GARMENT_PHYSICS_API, require_garment_physics_schema
from .layout import ATTACHMENT_SUBSET, GARMENT, GARMENT_PHYSICS_MATERIAL, MATERIALS, ROOT_NAME

PHYSICS_PARAMETERS = (
    "youngsModulus",
    "poissonsRatio",
    "density",
    "shearStiffness",
    "normalStiffness",
    "frictionAngle",
    "restShapeAlpha",
    "thickness",
)
PHYSICS_NAMESPACE = "garmentPhysics"
REST_POINTS_PRIMVAR = "restPoints"
ATTACHMENT_FAMILY = "attachment"
ATTACHMENT_FACE_PRIMVAR = "attachment:bodyFaceIndex"
ATTACHMENT_BARYCENTRIC_PRIMVAR = "attachment:bodyBarycentric"
DEFAULT_BODY_FRICTION = 0.5


def physics_attribute_name(parameter: str) -> str:
    return f"{PHYSICS_NAMESPACE}:{parameter}"


def normalize_physics(values: Mapping | None) -> dict[str, float]:
    """Accept camelCase (schema) or snake_case keys; refuse unknown keys and bad numbers."""
    result: dict[str, float] = {}
    for key, value in (values or {}).items():
        name = key.split(":")[-1]
        name = re.sub(r"_([a-z])", lambda match: match.group(1).upper(), name)
        if name not in PHYSICS_PARAMETERS:
            raise UsdInputError(f"unknown garment physics parameter {key!r}; known: {', '.join(PHYSICS_PARAMETERS)}")
        number = float(value)
        if not np.isfinite(number):
            raise UsdInputError(f"garment physics {key!r} is {number}")
        result[name] = number
    return result


def physics_fallbacks() -> dict[str, float]:
    """The schema's fallback values (schemas/generatedSchema.usda)."""
    require_garment_physics_schema()
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(GARMENT_PHYSICS_API)
    return {p: float(definition.GetAttributeFallbackValue(physics_attribute_name(p))) for p in PHYSICS_PARAMETERS}


def _author_physics(prim: Usd.Prim, physics: Mapping[str, float]) -> None:
    prim.ApplyAPI(GARMENT_PHYSICS_API)
    for name, value in physics.items():
        prim.GetAttribute(physics_attribute_name(name)).Set(float(value))


def _author_physics_material(stage: Usd.Stage, density: float | None, body_friction: float | None) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, GARMENT_PHYSICS_MATERIAL)
    material_api = UsdPhysics.MaterialAPI.Apply(material.GetPrim())
    if density is not None:
        material_api.CreateDensityAttr(float(density))
    if body_friction is not None:
        material_api.CreateStaticFrictionAttr(float(body_friction))
        material_api.CreateDynamicFrictionAttr(float(body_friction))
    return material


def write_garment(
    path: str | os.PathLike,
    *,
    rest_points,
    faces,
    attachment_vertex_ids,
    attachment_body_face_ids,
    attachment_barycentrics,
    fps: float,
    provenance: Mapping | None = None,
    uv=None,
    points=None,
    normals=None,
    physics: Mapping | None = None,
    body_friction: float = DEFAULT_BODY_FRICTION,
) -> Path:
    """Write garment.usdc.

    rest_points (V,3) metres; faces (F,3); attachment_vertex_ids (A,) garment vertices that
    follow the body, attachment_body_face_ids (A,) the body triangle each rides on,
    attachment_barycentrics (A,3) its barycentric coordinates; uv (V,2) or (F*3,2);
    points (V,3) the captured garment if different from the rest shape; normals (V,3)
    (computed from points if omitted); physics: GarmentPhysicsAPI values to author
    (camelCase or snake_case keys; unset ones use the schema fallbacks);
    body_friction: Coulomb friction garment/body for the physics material.
    """
    require_garment_physics_schema()
    rest_points = as_finite("rest_points", rest_points, np.float32, (3,), ndim=2)
    vertex_count = len(rest_points)
    faces = triangle_faces("faces", faces, vertex_count)
    points = rest_points if points is None else as_finite("points", points, np.float32, (vertex_count, 3), ndim=2)
    normals = vertex_normals(points, faces) if normals is None else as_finite("normals", normals, np.float32, (vertex_count, 3), ndim=2)
    attached = as_finite("attachment_vertex_ids", attachment_vertex_ids, np.int32, ndim=1)
    attached_faces = as_finite("attachment_body_face_ids", attachment_body_face_ids, np.int32, ndim=1)
    barycentrics = as_finite("attachment_barycentrics", attachment_barycentrics, np.float32, (3,), ndim=2)
    if not (len(attached) == len(attached_faces) == len(barycentrics)):
        raise UsdInputError("attachment_vertex_ids, attachment_body_face_ids and attachment_barycentrics differ in length")
    if attached.size and (attached.min() < 0 or attached.max() >= vertex_count):
        raise UsdInputError(f"attachment_vertex_ids: index out of range [0, {vertex_count})")
    if len(np.unique(attached)) != len(attached):
        raise UsdInputError("attachment_vertex_ids: repeated vertex ids")
    physics_values = normalize_physics(physics)

    stage = new_stage(ROOT_NAME, provenance, fps)
    define_root(stage)
    mesh = UsdGeom.Mesh.Define(stage, GARMENT)
    author_mesh_topology(mesh, points, faces)
    mesh.CreateNormalsAttr(_vt.vec3f_array(normals))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    author_uv(mesh, uv, vertex_count, faces)
    primvars = UsdGeom.PrimvarsAPI(mesh)
    primvars.CreatePrimvar(REST_POINTS_PRIMVAR, Sdf.ValueTypeNames.Point3fArray, UsdGeom.Tokens.vertex).Set(
        _vt.vec3f_array(rest_points)
    )

    # Per-vertex binding (free vertices: face -1, zero barycentrics) so DCCs that import
    # primvars as mesh attributes keep it aligned with the vertices.
    face_per_vertex = np.full(vertex_count, -1, np.int32)
    face_per_vertex[attached] = attached_faces
    barycentric_per_vertex = np.zeros((vertex_count, 3), np.float32)
    barycentric_per_vertex[attached] = barycentrics
    primvars.CreatePrimvar(ATTACHMENT_FACE_PRIMVAR, Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
        _vt.int_array(face_per_vertex)
    )
    primvars.CreatePrimvar(ATTACHMENT_BARYCENTRIC_PRIMVAR, Sdf.ValueTypeNames.Float3Array, UsdGeom.Tokens.vertex).Set(
        _vt.vec3f_array(barycentric_per_vertex)
    )
    UsdGeom.Subset.CreateGeomSubset(
        mesh, ATTACHMENT_SUBSET.name, UsdGeom.Tokens.point, _vt.int_array(np.sort(attached)), ATTACHMENT_FAMILY,
        UsdGeom.Tokens.unrestricted,
    )

    _author_physics(mesh.GetPrim(), physics_values)
    UsdGeom.Scope.Define(stage, MATERIALS)
    density = physics_values.get("density", physics_fallbacks()["density"])
    material = _author_physics_material(stage, density, body_friction)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(
        material, UsdShade.Tokens.weakerThanDescendants, "physics"
    )
    return save_stage_atomically(stage, path)


def write_physics_overlay(
    path: str | os.PathLike,
    *,
    physics: Mapping,
    fps: float,
    provenance: Mapping | None = None,
    body_friction: float | None = None,
) -> Path:
    """Write physics.usda: an `over` of /Avatar/Garment with the fitted GarmentPhysicsAPI
    values (and the physics material's density/friction kept in step). Layered above
    garment.usdc in asset.usda; it edits nothing in garment.usdc itself."""
    require_garment_physics_schema()
    physics_values = normalize_physics(physics)
    stage = new_stage(ROOT_NAME, provenance, fps, file_format="usda")
    over_root(stage)
    _author_physics(stage.OverridePrim(GARMENT), physics_values)
    if "density" in physics_values or body_friction is not None:
        material_prim = stage.OverridePrim(GARMENT_PHYSICS_MATERIAL)
        material_api = UsdPhysics.MaterialAPI.Apply(material_prim)
        if "density" in physics_values:
            material_api.CreateDensityAttr(physics_values["density"])
        if body_friction is not None:
            material_api.CreateStaticFrictionAttr(float(body_friction))
            material_api.CreateDynamicFrictionAttr(float(body_friction))
    return save_stage_atomically(stage, path)


def read_garment_physics(stage_or_path) -> dict[str, float]:
    """GarmentPhysicsAPI values as composed (strongest layer wins: a user's edit in
    asset.usda or a shot beats physics.usda beats garment.usdc beats the fallbacks)."""
    from .readers import open_stage

    require_garment_physics_schema()
    stage = open_stage(stage_or_path)  # keep the stage alive while its prim is used
    prim = stage.GetPrimAtPath(GARMENT)
    if not prim or not prim.HasAPI(GARMENT_PHYSICS_API):
        raise LookupError(f"no {GARMENT_PHYSICS_API} garment at {GARMENT}")
    return {p: float(prim.GetAttribute(physics_attribute_name(p)).Get()) for p in PHYSICS_PARAMETERS}


@dataclass
class GarmentAsset:
    """What read_garment returns (all as composed on the stage)."""

    points: np.ndarray  # (V,3) float32
    rest_points: np.ndarray  # (V,3) float32
    faces: np.ndarray  # (F,3) int32
    normals: np.ndarray | None
    uv: np.ndarray | None
    attachment_vertex_ids: np.ndarray  # (A,) int32, sorted
    attachment_body_face_ids: np.ndarray  # (A,) int32
    attachment_barycentrics: np.ndarray  # (A,3) float32
    physics: dict[str, float] = field(default_factory=dict)
    body_friction: float | None = None
    fps: float = 0.0


def read_garment(stage_or_path) -> GarmentAsset:
    """Read the garment from garment.usdc, asset.usda or a shot (at the default time)."""
    from .readers import open_stage, read_mesh_topology

    stage = open_stage(stage_or_path)
    prim = stage.GetPrimAtPath(GARMENT)
    if not prim:
        raise LookupError(f"{stage.GetRootLayer().identifier}: no garment at {GARMENT}")
    mesh = UsdGeom.Mesh(prim)
    points, faces, uv = read_mesh_topology(mesh)
    primvars = UsdGeom.PrimvarsAPI(prim)
    rest = primvars.GetPrimvar(REST_POINTS_PRIMVAR)
    rest_points = np.asarray(rest.Get(), np.float32) if rest and rest.HasValue() else points.copy()
    normals_value = mesh.GetNormalsAttr().Get()
    normals = np.asarray(normals_value, np.float32) if normals_value is not None else None

    subset_prim = stage.GetPrimAtPath(ATTACHMENT_SUBSET)
    attached = np.asarray(UsdGeom.Subset(subset_prim).GetIndicesAttr().Get(), np.int32) if subset_prim else np.zeros(0, np.int32)
    face_per_vertex = np.asarray(primvars.GetPrimvar(ATTACHMENT_FACE_PRIMVAR).Get(), np.int32)
    barycentric_per_vertex = np.asarray(primvars.GetPrimvar(ATTACHMENT_BARYCENTRIC_PRIMVAR).Get(), np.float32)

    body_friction = None
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial("physics")
    if material:
        friction = UsdPhysics.MaterialAPI(material.GetPrim()).GetDynamicFrictionAttr().Get()
        body_friction = float(friction) if friction is not None else None
    return GarmentAsset(
        points=points,
        rest_points=rest_points,
        faces=faces,
        normals=normals,
        uv=uv,
        attachment_vertex_ids=attached,
        attachment_body_face_ids=face_per_vertex[attached],
        attachment_barycentrics=barycentric_per_vertex[attached],
        physics=read_garment_physics(stage),
        body_friction=body_friction,
        fps=stage.GetTimeCodesPerSecond(),
    )
