"""Everything avatarbake reads from or writes to USD. Functions take and return numpy arrays.

Importing this package registers the GarmentPhysicsAPI schema plugin (schemas/) before
anything here touches USD's schema registry, unless AVATARBAKE_SCHEMA_PLUGIN=off asks to see
USD as an application without it does (`avatarbake validate --as-consumer`).
"""
import os as _os

from ._plugin import register_schema_plugin as _register_schema_plugin

if _os.environ.get("AVATARBAKE_SCHEMA_PLUGIN", "on") != "off":
    _register_schema_plugin()

from ._plugin import GARMENT_PHYSICS_API, SchemaPluginError, require_garment_physics_schema  # noqa: E402
from ._common import UsdInputError  # noqa: E402
from .body import BodyRig, read_body, write_body_mesh_sequence, write_body_rig  # noqa: E402
from .garment import (  # noqa: E402
    PHYSICS_PARAMETERS,
    GarmentAsset,
    physics_fallbacks,
    read_garment,
    read_garment_physics,
    write_garment,
    write_physics_overlay,
)
from .validation import ValidationIssue, UsdValidationFailed, assert_valid, validate, validation_errors  # noqa: E402
from .splats import GaussianSplats, read_gaussians, write_gaussians  # noqa: E402
from .ply import read_gaussians_ply, write_gaussians_ply  # noqa: E402
from .assembly import BakedGarment, SplatFrames, read_baked_garment, read_baked_splats, write_asset, write_bake  # noqa: E402
from .clips import CLIP_FOLDER, MANIFEST_NAME, clip_file_name, clip_ranges  # noqa: E402
from .scene import SceneColliderError, SceneColliders, read_scene_colliders  # noqa: E402
from . import layout  # noqa: E402

__all__ = [
    "GARMENT_PHYSICS_API", "PHYSICS_PARAMETERS", "SchemaPluginError", "UsdInputError", "require_garment_physics_schema",
    "write_body_rig", "write_body_mesh_sequence", "read_body", "BodyRig",
    "write_garment", "write_physics_overlay", "read_garment", "read_garment_physics", "physics_fallbacks", "GarmentAsset",
    "GaussianSplats", "write_gaussians", "read_gaussians", "write_gaussians_ply", "read_gaussians_ply",
    "write_asset", "write_bake", "SplatFrames", "read_baked_garment", "read_baked_splats", "BakedGarment",
    "CLIP_FOLDER", "MANIFEST_NAME", "clip_file_name", "clip_ranges",
    "validate", "validation_errors", "assert_valid", "ValidationIssue", "UsdValidationFailed", "layout",
]
