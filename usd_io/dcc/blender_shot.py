"""Blender side of usd_io.dcc.blender_import (runs under Blender's Python, bpy 4.5; no pxr):

    python blender_shot.py --usd SHOT.usda --sidecar DIR --blend OUT.blend

Imports the shot with Blender's USD importer, then sets the scene's fps and frame range from
DIR/shot.json, adds one point cloud per DIR/splats_<part>.npz under the Gaussians object, and
sets the garment object's custom properties from the physics values. Writes OUT.blend and
DIR/report.json.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import bpy
import numpy as np

SPLAT_OBJECTS = {"body": "BodySplats", "garment": "GarmentSplats"}


def find_object(name: str, parent_name: str | None = None):
    for obj in bpy.data.objects:
        if obj.name == name and (parent_name is None or (obj.parent is not None and obj.parent.name == parent_name)):
            return obj
    return None


def point_cloud(name: str, arrays, parent):
    """A POINTCLOUD object with position and per-point splat attributes (a vertex-only mesh
    converted: Blender 4.5's Python cannot size a point cloud directly)."""
    count = len(arrays["positions"])
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(count)
    mesh.vertices.foreach_set("co", arrays["positions"].reshape(-1))
    for attribute, kind, field, values in (("scale", "FLOAT_VECTOR", "vector", arrays["scales"]),
                                           ("rotation", "QUATERNION", "value", arrays["rotations"]),
                                           ("opacity", "FLOAT", "value", arrays["opacities"]),
                                           ("color", "FLOAT_COLOR", "color", np.column_stack(
                                               [arrays["colors"], arrays["opacities"]]))):
        mesh.attributes.new(attribute, kind, "POINT").data.foreach_set(field, np.ascontiguousarray(values, np.float32).reshape(-1))
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if parent is not None:
        obj.parent = parent            # the importer's Y-up to Z-up rotation sits on the root
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.ops.object.convert(target="POINTCLOUD")
    return bpy.context.view_layer.objects.active


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--usd", required=True)
    parser.add_argument("--sidecar", required=True)
    parser.add_argument("--blend", required=True)
    args = parser.parse_args(argv)
    sidecar = Path(args.sidecar)
    meta = json.loads((sidecar / "shot.json").read_text())

    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(filepath=args.usd, import_skeletons=True, set_frame_range=True,
                                   import_subdiv=False, validate_meshes=False, merge_parent_xform=False,
                                   import_materials=False, create_world_material=False)
    scene = bpy.context.scene
    fps = float(meta["fps"])
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    scene.frame_start, scene.frame_end = math.floor(meta["start"]), math.ceil(meta["end"])

    parent = find_object("Gaussians", "Avatar") or find_object("Avatar")
    clouds = {}
    for part, name in SPLAT_OBJECTS.items():
        path = sidecar / f"splats_{part}.npz"
        if path.exists():
            with np.load(path, allow_pickle=False) as data:
                cloud = point_cloud(name, {k: data[k] for k in data.files}, parent)
            clouds[part] = {"object": cloud.name, "type": cloud.type, "points": len(cloud.data.points),
                            "attributes": sorted(a.name for a in cloud.data.attributes if not a.name.startswith("."))}
    garment = find_object("Garment", "Avatar")
    if garment is not None:
        for key, value in meta["physics"].items():
            garment[key] = value
    bpy.ops.wm.save_as_mainfile(filepath=args.blend)
    report = {"blender": bpy.app.version_string, "import_result": sorted(result),
              "fps": scene.render.fps / scene.render.fps_base, "frame_start": scene.frame_start,
              "frame_end": scene.frame_end, "splats": clouds,
              "garment_properties": {k: garment[k] for k in meta["physics"]} if garment is not None else None}
    (sidecar / "report.json").write_text(json.dumps(report, indent=1))
    return 0 if garment is not None else 3


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
