"""Motions the garment is simulated for, shared by the simulate/bake/eval stages (not a stage).

A `[[motion]]` entry's `source` says where the body motion comes from:

* ``capture:<clip>``: a clip of the capture (its body frames, and its first tracked garment
  frame as the start state, moving with the velocity its first tracked frames show);
* ``file:<path.npz>``: per-frame local joint transforms ``local_transforms (N, J, 4, 4)`` for
  the capture's rig (column-vector matrices, like body/rig.npz). The motion must start in the
  pose of the training clip's first frame, where the garment's rest shape was captured.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage import ProjectPath, StageError


@dataclass
class BodyMotion:
    name: str
    frame_start: int
    fps: float
    body_frames: np.ndarray                 # (N, Vb, 3) posed body vertices
    local_transforms: np.ndarray | None     # (N, J, 4, 4) for rig bodies
    garment_start: np.ndarray               # (V, 3) garment at the first frame
    tracked: np.ndarray | None              # (N, V, 3) tracked garment, if the capture has it
    garment_start_velocity: np.ndarray | None = None  # (V, 3) [m/s] from the tracked frames, if any

    def start_velocity(self, use: bool) -> np.ndarray | None:
        """The garment's velocity at the first frame where `use` and the motion has one, else None (rest)."""
        return self.garment_start_velocity if use else None


def source_kind(source: str) -> tuple[str, str]:
    kind, _, value = (source or "").partition(":")
    if kind not in ("capture", "file") or not value:
        raise StageError(f"motion source {source!r}: expected 'capture:<clip>' or 'file:<path.npz>'")
    return kind, value


def motion_inputs(motion: dict) -> dict:
    """Extra inputs a motion needs (a motion file is a project input)."""
    kind, value = source_kind(motion.get("source", ""))
    return {"motion_file": ProjectPath(value)} if kind == "file" else {}


def pose_body(cap, local_transforms: np.ndarray) -> np.ndarray:
    from stages.capture.skinning import pose_vertices

    return pose_vertices(cap["rig_rest_vertices"], cap["rig_skin_indices"], cap["rig_skin_weights"],
                         cap["rig_bind_transforms"], cap["rig_parents"], local_transforms)


def load_motion(cap, motion: dict, inputs: dict, train_clip: str = "train", max_frames: int = 0) -> BodyMotion:
    kind, value = source_kind(motion.get("source", ""))
    fps = cap.fps
    if kind == "capture":
        window = cap.clip_slice(value)
        if max_frames:
            window = slice(window.start, min(window.stop, window.start + max_frames))
        frame_start = int(cap["frame_range"][0]) + window.start
        local = cap["rig_local_transforms"][window] if "rig_local_transforms" in cap.arrays else None
        body = pose_body(cap, local) if local is not None else cap["body_frames"][window]
        tracked = cap["garment_frames"][window]
        from solver.fit import tracked_start_velocity

        return BodyMotion(motion["name"], frame_start, fps, body, local, resolved(cap, tracked[0], body[0]), tracked,
                          tracked_start_velocity(tracked, fps))
    if "rig_local_transforms" not in cap.arrays:
        raise StageError(f"motion {motion['name']!r}: a motion file needs a capture with a body rig")
    with np.load(inputs["motion_file"], allow_pickle=False) as data:
        if "local_transforms" not in data.files:
            raise StageError(f"{inputs['motion_file']}: no 'local_transforms' array")
        local = np.asarray(data["local_transforms"], np.float64)
    joints = len(cap["rig_parents"])
    if local.ndim != 4 or local.shape[1:] != (joints, 4, 4) or not np.all(np.isfinite(local)):
        raise StageError(f"{inputs['motion_file']}: local_transforms must be finite (N, {joints}, 4, 4), "
                         f"got {local.shape}")
    if max_frames:
        local = local[:max_frames]
    return BodyMotion(motion["name"], 0, fps, pose_body(cap, local), local,
                      garment_rest(cap, train_clip), None)


def attachment_of(cap):
    """(vertex ids, body triangles, barycentrics, offsets along the triangle normal [m])."""
    return (cap["attach_vertex_ids"], cap["attach_body_faces"], cap["attach_barycentric"],
            cap["attach_normal_offset"])


# Tracked garments dip into the body here and there (the capture's own simulator has a contact
# tolerance; real trackers are worse). Start states and rest shapes are moved this far outside.
PENETRATION_OFFSET_M = 0.01


def resolved(cap, garment: np.ndarray, body_vertices: np.ndarray) -> np.ndarray:
    from solver.mpm import push_out_of_body

    return push_out_of_body(garment, body_vertices, cap["body_faces"], PENETRATION_OFFSET_M,
                            keep_ids=cap["attach_vertex_ids"])[0]


def garment_rest(cap, train_clip: str) -> np.ndarray:
    """The rest shape: the training clip's first tracked frame, resolved out of the body."""
    first = cap.clip_slice(train_clip).start
    return resolved(cap, cap["garment_frames"][first], body_at(cap, first))


def body_at(cap, index: int) -> np.ndarray:
    if "rig_local_transforms" in cap.arrays:
        return pose_body(cap, cap["rig_local_transforms"][index:index + 1])[0]
    return cap["body_frames"][index]
