"""Regenerate bench/data/gpu_scene.npz (needs the full dev venv: scipy, the capture generator).

    PYTHONPATH=. .venv/bin/python bench/data/make_gpu_scene.py

The GPU machine has only warp + numpy, so bench_gpu.py reads the scene from this file:
`dress_*` a >= 10k-vertex dress on the 14k-face mannequin walking (10 frames, 25 fps);
`skirt_*` the demo skirt (720 vertices) for the CPU-vs-GPU agreement case (4 frames).
"""
from pathlib import Path

import numpy as np

from stages.capture import make_scene


def arrays(prefix, scene, n_frames):
    g = scene.garment
    return {
        f"{prefix}_vertices": g.vertices.astype(np.float32),
        f"{prefix}_faces": g.faces.astype(np.int32),
        f"{prefix}_att_vertex": g.attachment.vertex_ids.astype(np.int32),
        f"{prefix}_att_face": g.attachment.body_faces.astype(np.int32),
        f"{prefix}_att_bary": g.attachment.barycentric.astype(np.float32),
        f"{prefix}_body_faces": scene.body.faces.astype(np.int32),
        f"{prefix}_body_frames": scene.body_frames[:n_frames].astype(np.float32),
        f"{prefix}_fps": np.float32(scene.fps),
    }


def main():
    out = {}
    dress = make_scene(garment="dress", clips=(("test", "walk"),), frames_per_clip=10, garment_resolution=1.3)
    out.update(arrays("dress", dress, 10))
    skirt = make_scene(garment="skirt", clips=(("test", "walk"),), frames_per_clip=5, garment_resolution=0.5)
    out.update(arrays("skirt", skirt, 5))
    path = Path(__file__).with_name("gpu_scene.npz")
    np.savez_compressed(path, **out)
    print(path, path.stat().st_size, {k: v.shape for k, v in out.items()})


if __name__ == "__main__":
    main()
