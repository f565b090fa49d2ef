"""Area-weighted vertex normals for a sequence of meshes of one topology (a Warp kernel)."""
from __future__ import annotations

import numpy as np
import warp as wp


@wp.kernel
def accumulate_face_normals(points: wp.array2d(dtype=wp.vec3), faces: wp.array(dtype=wp.vec3i),
                            normals: wp.array2d(dtype=wp.vec3)):
    frame, f = wp.tid()
    tri = faces[f]
    a = points[frame, tri[0]]
    # The cross product's length is twice the area: area weighting for free.
    n = wp.cross(points[frame, tri[1]] - a, points[frame, tri[2]] - a)
    wp.atomic_add(normals, frame, tri[0], n)
    wp.atomic_add(normals, frame, tri[1], n)
    wp.atomic_add(normals, frame, tri[2], n)


@wp.kernel
def normalize_rows(normals: wp.array2d(dtype=wp.vec3)):
    frame, v = wp.tid()
    n = normals[frame, v]
    length = wp.length(n)
    normals[frame, v] = wp.where(length > 1.0e-20, n / length, wp.vec3(0.0, 1.0, 0.0))


def vertex_normals_sequence(points, faces, device: str = "cpu") -> np.ndarray:
    """(N, V, 3) points, (F, 3) faces -> (N, V, 3) float32 unit normals (+Y where undefined)."""
    points = np.ascontiguousarray(points, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    n_frames, n_verts = points.shape[:2]
    p = wp.array(points, dtype=wp.vec3, device=device)
    f = wp.array(faces, dtype=wp.vec3i, device=device)
    normals = wp.zeros((n_frames, n_verts), dtype=wp.vec3, device=device)
    wp.launch(accumulate_face_normals, dim=(n_frames, len(faces)), inputs=[p, f, normals], device=device)
    wp.launch(normalize_rows, dim=(n_frames, n_verts), inputs=[normals], device=device)
    return normals.numpy()
