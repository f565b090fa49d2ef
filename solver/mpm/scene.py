"""Scene colliders beyond the body: extra meshes (a chair, a floor, a door frame) per frame.

They go through the body's own collider (the feed-forward mesh-collider velocity projection):
their faces are appended after the body's, their vertices after the body's in every frame. The
body's faces stay first, so attachment triangle ids are unchanged, and `closed_body_faces`
(the returned count) keeps the depth probe and the start-up push-out, which need a closed mesh
(winding number), on the body alone. Scene meshes need not be closed (a floor is one plane).
"""

from __future__ import annotations

import numpy as np


def append_colliders(body_faces, body_frames, scene_faces, scene_frames):
    """(faces, frames, closed_body_faces) of the body with the scene's meshes appended.

    body_faces (Fb,3), body_frames (N,Vb,3); scene_faces (Fs,3) indexing scene points,
    scene_frames (Vs,3) for a static scene or (N,Vs,3) sampled at the body's frames [m].
    Pass the returned frames/faces as simulate_garment's body_frames/body_faces and
    closed_body_faces=closed_body_faces.
    """
    bf = np.asarray(body_faces, dtype=np.int64).reshape(-1, 3)
    frames = np.asarray(body_frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[2] != 3 or frames.shape[0] < 1:
        raise ValueError(f"body_frames must be (N, Vb, 3), got {frames.shape}")
    sf = np.asarray(scene_faces, dtype=np.int64).reshape(-1, 3)
    sx = np.asarray(scene_frames, dtype=np.float64)
    if sx.ndim == 2:
        sx = np.broadcast_to(sx, (frames.shape[0],) + sx.shape)
    if sx.ndim != 3 or sx.shape[2] != 3:
        raise ValueError(f"scene points must be (Vs, 3) or (N, Vs, 3), got {sx.shape}")
    if sx.shape[0] != frames.shape[0]:
        raise ValueError(f"scene has {sx.shape[0]} frames, the body {frames.shape[0]}")
    if not np.all(np.isfinite(sx)):
        raise ValueError("scene points contain non-finite values")
    if sf.size and (sf.min() < 0 or sf.max() >= sx.shape[1]):
        raise ValueError(f"scene faces index outside the {sx.shape[1]} scene points")
    n_vb = frames.shape[1]
    faces = np.concatenate([bf, sf + n_vb]).astype(np.int32)
    out = np.concatenate([frames, sx], axis=1)
    return faces, out, int(bf.shape[0])
