"""Run under a Blender 5.3+ Python (bpy 5.x, Python 3.13; bench/blender5_ply.py runs it):

    python blender5_ply_read.py FILE.ply OUT_DIR

Imports a 3DGS .ply with Blender's own PLY importer, which reads Gaussian splats natively from
5.3, and saves each attribute of the point cloud it makes as OUT_DIR/<attribute>.npy, with
OUT_DIR/report.json naming the object, its type, point count and attribute types.
"""
import json
import sys
from pathlib import Path

import bpy
import numpy as np

WIDTH = {"FLOAT": 1, "FLOAT_VECTOR": 3, "QUATERNION": 4, "FLOAT_COLOR": 4, "FLOAT4": 4}
FIELD = {"FLOAT": "value", "FLOAT_VECTOR": "vector", "QUATERNION": "value", "FLOAT_COLOR": "color", "FLOAT4": "vector"}


def main(path: str, out: str) -> int:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.wm.ply_import(filepath=path)
    objects = list(bpy.data.objects)
    report = {"blender": bpy.app.version_string, "import_result": sorted(result),
              "objects": [{"name": o.name, "type": o.type} for o in objects], "attributes": {}}
    clouds = [o for o in objects if o.type == "POINTCLOUD"]
    if clouds:
        cloud = clouds[0]
        report["points"] = len(cloud.data.points)
        for attribute in cloud.data.attributes:
            report["attributes"][attribute.name] = attribute.data_type
            width = WIDTH.get(attribute.data_type)
            if width is None or attribute.name.startswith("."):
                continue
            values = np.empty(len(cloud.data.points) * width, np.float32)
            attribute.data.foreach_get(FIELD[attribute.data_type], values)
            np.save(out / f"{attribute.name.replace(':', '_')}.npy", values.reshape(-1, width) if width > 1 else values)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    return 0 if clouds else 3


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
