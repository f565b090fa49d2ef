"""Run under the Blender venv's python (bpy 4.5, numpy<2), not the main env:

    .venv-blender/bin/python tests/dcc/blender_import.py --usd shot.usda --out DIR \
        --frames 1001,1003.5,1006 --prim /Avatar/Garment --prim /Avatar/Body/BodyMesh

Imports a USD stage headless with Blender's own importer (`bpy.ops.wm.usd_import`), steps the
scene to each frame and dumps, for every requested prim, the depsgraph-evaluated mesh
(modifiers applied: Armature for a UsdSkel body, MeshSequenceCache for time-sampled points)
in Blender world space (Z up, as Blender sees it: no conversion back here, the test does it):

    DIR/<prim path with / -> _>.npy       (len(frames), V, 3) float64 world positions
    DIR/<prim path with / -> _>.faces.npy  (F, 3) int64 polygon vertex indices (triangles)
    DIR/<prim path with / -> _>.velocity.npy  (len(frames), V, 3) float64 world-space 'velocity'
                                           point attribute (what motion blur uses), if present
    DIR/report.json                        scene frame range/fps, object parenting, modifiers,
                                           root object matrix, Blender version, import result

Objects are matched to prims by their parent chain of names (the importer names each object
after its prim and keeps the prim hierarchy as object parenting); a prim that does not map to
exactly one mesh object is an error, reported in report.json and by exit status 3.
Imports nothing but this file's arguments; no pxr here (bpy bundles its own USD, no Python API).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import bpy
import numpy as np


def object_path(obj) -> str:
    names = []
    while obj is not None:
        names.append(obj.name)
        obj = obj.parent
    return "/" + "/".join(reversed(names))


def evaluated_world_points(obj, depsgraph) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(V,3) world points, (F,3) triangles and (V,3) world 'velocity' attribute (None if absent)
    of the depsgraph-evaluated mesh."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        local = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", local)
        local = local.reshape(-1, 3).astype(np.float64)
        world = np.array(evaluated.matrix_world, dtype=np.float64)  # column-vector convention
        points = local @ world[:3, :3].T + world[:3, 3]
        faces = [tuple(polygon.vertices) for polygon in mesh.polygons]
        velocity = None
        attribute = mesh.attributes.get("velocity")
        if attribute is not None and attribute.domain == "POINT" and attribute.data_type == "FLOAT_VECTOR":
            values = np.empty(len(mesh.vertices) * 3, np.float32)
            attribute.data.foreach_get("vector", values)
            velocity = values.reshape(-1, 3).astype(np.float64) @ world[:3, :3].T  # a direction: no translation
    finally:
        evaluated.to_mesh_clear()
    if any(len(face) != 3 for face in faces):
        raise RuntimeError(f"{obj.name}: non-triangle polygon after import")
    return points, np.array(faces, np.int64).reshape(-1, 3), velocity


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--usd", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--frames", required=True, help="comma-separated Blender frames (a fraction = subframe)")
    parser.add_argument("--prim", action="append", required=True, help="prim path of a mesh to dump")
    parser.add_argument("--fps", type=float, default=None, help="set the scene's fps after import")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = [float(f) for f in args.frames.split(",")]

    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.usd_import(
        filepath=str(Path(args.usd).resolve()),
        import_skeletons=True,  # UsdSkel -> Armature + Armature modifier + vertex groups + action
        import_blendshapes=True,
        set_frame_range=True,  # scene start/end from the stage's start/end time codes
        import_subdiv=False,  # keep the authored topology: no Subdivision Surface modifier
        validate_meshes=False,  # validation may merge/remove vertices: keep USD's vertex order
        merge_parent_xform=False,  # one object per prim, so parent chains spell prim paths
        apply_unit_conversion_scale=True,
        scale=1.0,
        import_materials=False,
        create_world_material=False,
    )
    scene = bpy.context.scene
    fps_after_import = scene.render.fps / scene.render.fps_base  # the importer does not set it
    if args.fps is not None:
        scene.render.fps, scene.render.fps_base = int(round(args.fps)), 1.0

    by_path = {}
    for obj in bpy.data.objects:
        by_path.setdefault(object_path(obj), []).append(obj)
    report = {
        "blender": bpy.app.version_string,
        "import_result": sorted(result),
        "frame_start": scene.frame_start,
        "frame_end": scene.frame_end,
        "fps_after_import": fps_after_import,
        "fps": scene.render.fps / scene.render.fps_base,
        "usd_version": list(bpy.app.usd.version),
        "objects": {
            path: {
                "type": obj.type,
                "modifiers": [modifier.type for modifier in getattr(obj, "modifiers", [])],
                "vertex_groups": [group.name for group in getattr(obj, "vertex_groups", [])],
                "matrix_world": [list(row) for row in obj.matrix_world],
                "action": obj.animation_data.action.name if obj.animation_data and obj.animation_data.action else None,
                "bones": [bone.name for bone in obj.data.bones] if obj.type == "ARMATURE" else None,
            }
            for path, objs in sorted(by_path.items())
            for obj in objs
        },
        "frames": frames,
        "errors": [],
    }
    targets = {}
    for prim in args.prim:
        candidates = [obj for obj in by_path.get(prim, []) if obj.type == "MESH"]
        if len(candidates) != 1:
            report["errors"].append(f"{prim}: {len(candidates)} mesh objects with that parent chain")
        else:
            targets[prim] = candidates[0]

    samples = {prim: [] for prim in targets}
    velocities = {prim: [] for prim in targets}
    faces = {}
    for frame in frames:
        scene.frame_set(int(np.floor(frame)), subframe=float(frame - np.floor(frame)))
        depsgraph = bpy.context.evaluated_depsgraph_get()
        for prim, obj in targets.items():
            points, faces[prim], velocity = evaluated_world_points(obj, depsgraph)
            samples[prim].append(points)
            velocities[prim].append(velocity)
    for prim, frames_points in samples.items():
        stem = prim.strip("/").replace("/", "_")
        np.save(out / f"{stem}.npy", np.stack(frames_points))
        np.save(out / f"{stem}.faces.npy", faces[prim])
        if all(v is not None for v in velocities[prim]):
            np.save(out / f"{stem}.velocity.npy", np.stack(velocities[prim]))
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return 3 if report["errors"] else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
