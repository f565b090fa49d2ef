"""Run under the Blender venv's python: open a .blend written by `avatarbake blender-import`
and dump what a user would find in it.

    .venv-blender/bin/python tests/dcc/blend_dump.py --blend X.blend --out DIR --frames 1001,1003

DIR/report.json: scene fps and frame range, every POINTCLOUD object (points, attribute names),
the garment object's custom properties; DIR/<name>.<attribute>.npy for each point cloud
attribute; DIR/garment.npy: (len(frames), V, 3) depsgraph-evaluated world points of the
garment object at each frame.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from blender_import import evaluated_world_points  # noqa: E402

WIDTH = {"FLOAT": 1, "FLOAT_VECTOR": 3, "QUATERNION": 4, "FLOAT_COLOR": 4}
FIELD = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "QUATERNION": "value", "FLOAT_COLOR": "color"}


def main(argv):
    parser = argparse.ArgumentParser()
    parser.add_argument("--blend", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--frames", required=True)
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.open_mainfile(filepath=args.blend)
    scene = bpy.context.scene
    report = {"fps": scene.render.fps / scene.render.fps_base, "frame_start": scene.frame_start,
              "frame_end": scene.frame_end, "clouds": {}, "garment_properties": None}
    for obj in bpy.data.objects:
        if obj.type != "POINTCLOUD":
            continue
        attributes = {}
        for attribute in obj.data.attributes:
            if attribute.name.startswith(".") or attribute.data_type not in WIDTH:
                continue
            width = WIDTH[attribute.data_type]
            values = np.empty(len(obj.data.points) * width, np.float32)
            attribute.data.foreach_get(FIELD[attribute.data_type] if attribute.name != "position" else "vector", values)
            np.save(out / f"{obj.name}.{attribute.name}.npy", values.reshape(-1, width) if width > 1 else values)
            attributes[attribute.name] = attribute.data_type
        world = np.array(obj.matrix_world, dtype=np.float64)
        report["clouds"][obj.name] = {"points": len(obj.data.points), "attributes": attributes,
                                      "parent": obj.parent.name if obj.parent else None,
                                      "matrix_world": world.tolist()}
    garment = next((o for o in bpy.data.objects if o.name == "Garment" and o.type == "MESH"), None)
    if garment is not None:
        report["garment_properties"] = {k: float(garment[k]) for k in garment.keys() if k.startswith("garmentPhysics:")}
        frames, points = [float(f) for f in args.frames.split(",")], []
        for frame in frames:
            scene.frame_set(int(frame))
            points.append(evaluated_world_points(garment, bpy.context.evaluated_depsgraph_get())[0])
        np.save(out / "garment.npy", np.stack(points))
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]))
