"""Captures: the input format (load/validate/write) and the procedural generator parts.

Public API (the `ingest` and `synth` stages call these):

    load_capture(path) -> Capture                 # raises CaptureError(file, problem)
    validate_capture(path) -> list[CaptureError]  # [] when valid
    write_capture(folder, *, fps, cameras, clips, garment_frames, garment_faces, garment_uv,
                  attachment, images, masks=None, body_rig=None, body_frames=None, ...) -> Path
    make_cameras(n=8, width=256, height=256, ...) -> list[Camera]
    make_mannequin(variant="default" | "interpenetrating") -> Mannequin
    make_motion(name, num_frames, fps=25.0, rest_local=None, **params) -> Motion
    make_garment(kind="skirt" | "dress" | "coat", body, resolution=1.0) -> Garment
    make_scene(garment="skirt", clips=(("train", "walk"), ("test", "spin")), frames_per_clip=48,
               fps=25.0, variant="default", garment_resolution=1.0) -> SyntheticScene

Ground-truth cloth (Newton) and renders (Blender) live in groundtruth_newton.py and
blender_render.py; they produce the arrays write_capture takes.
"""
from .format import (
    Attachment, BodyRig, Camera, Capture, CaptureError, Clip, load_capture, read_ply,
    validate_capture, write_ply,
)
from .garments import GARMENTS, Garment, garment_skin_weights, make_garment
from .mannequin import JOINT_NAMES, PARENTS, Mannequin, make_mannequin
from .motions import MOTIONS, Motion, make_motion, yaw_turns_per_second
from .scene import SyntheticScene, make_scene
from .skinning import pose_vertices, skin_vertices, world_transforms
from .writer import look_at_camera, make_cameras, write_capture

__all__ = [
    "Attachment", "BodyRig", "Camera", "Capture", "CaptureError", "Clip", "GARMENTS", "Garment",
    "JOINT_NAMES", "MOTIONS", "Mannequin", "Motion", "PARENTS", "garment_skin_weights",
    "load_capture", "look_at_camera", "make_cameras", "make_garment", "make_mannequin",
    "make_motion", "make_scene", "SyntheticScene", "pose_vertices", "read_ply", "skin_vertices", "validate_capture",
    "world_transforms", "write_capture", "write_ply", "yaw_turns_per_second",
]
