"""Writing a capture folder, and the standard camera ring.

`write_capture` takes plain arrays (body rig and/or per-frame body vertices, per-frame garment
vertices, per-camera images and masks) so the generator's parts plug in without knowing the
file layout: the Newton ground truth supplies `garment_frames`, the Blender renders supply
`images`/`masks` (arrays, or paths of PNGs it already wrote, which are copied).

The folder appears atomically: everything is written to a temporary sibling folder, validated
with the same checks `ingest` runs, then renamed into place. A failure leaves any previous
capture at that path untouched.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .format import (
    FORMAT_NAME, FORMAT_VERSION, MANIFEST_NAME, Attachment, BodyRig, Camera, CaptureError, Clip,
    frame_file_name, validate_capture, write_ply,
)

ImageSource = np.ndarray | str | os.PathLike


def look_at_camera(name: str, center, target, width: int, height: int, fov_y_degrees: float,
                   world_up=(0.0, 1.0, 0.0)) -> Camera:
    """An OpenCV camera at `center` looking at `target` (x right, y down, z forward)."""
    center, target = np.asarray(center, float), np.asarray(target, float)
    forward = target - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(world_up, float))
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    focal = 0.5 * height / np.tan(0.5 * np.radians(fov_y_degrees))
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name, int(width), int(height), K, R, -R @ center)


def make_cameras(n: int = 8, width: int = 256, height: int = 256, radius: float = 3.6,
                 camera_height: float = 1.1, target=(0.0, 0.9, 0.0), fov_y_degrees: float = 42.0,
                 start_degrees: float = 0.0) -> list[Camera]:
    """A ring of `n` cameras around the subject, evenly spaced, all looking at `target`.

    Camera 0 is in front of the subject (+Z) and they go round counter-clockwise seen from
    above. The defaults keep a 1.8 m person in every view anywhere within ~0.8 m of the origin
    (a 48-frame walk at the default 0.5 m/s goes 0.9 m).
    """
    cameras = []
    for i in range(n):
        angle = np.radians(start_degrees) + 2 * np.pi * i / n
        center = (radius * np.sin(angle), camera_height, radius * np.cos(angle))
        cameras.append(look_at_camera(f"cam{i:02d}", center, target, width, height, fov_y_degrees))
    return cameras


def write_capture(
    folder: str | Path,
    *,
    fps: float,
    cameras: Sequence[Camera],
    clips: Sequence[Clip],
    garment_frames: np.ndarray,
    garment_faces: np.ndarray,
    garment_uv: np.ndarray | None,
    attachment: Attachment,
    images: Mapping[str, Sequence[ImageSource]],
    masks: Mapping[str, Sequence[ImageSource]] | None = None,
    body_rig: BodyRig | None = None,
    body_frames: np.ndarray | None = None,
    body_faces: np.ndarray | None = None,
    frame_start: int = 0,
    generator: dict | None = None,
    extra_files: Mapping[str, bytes | str] | None = None,
    description: str | None = None,
    faces_in_every_frame: bool = True,
    validate: bool = True,
) -> Path:
    """Write a capture folder (layout in docs/capture-format.md) and return its path.

    garment_frames: (N, Vg, 3) tracked garment vertices, one per frame from frame_start.
    images / masks: camera name -> N images: (H, W, 3) uint8 RGB (or (H, W) / bool for masks),
        or paths of existing PNG files, copied as they are.
    body_rig: skinned body with local_transforms (N, J, 4, 4); body_frames: (N, Vb, 3) posed
        body vertices written as body/<frame>.ply (with body_faces, or the rig's faces). Give
        one or both.
    generator: provenance stored in the manifest (seed, versions). extra_files: other files to
        place in the folder, e.g. {"truth/physics.json": ...} for ground-truth material values
        that no fitting stage should read (they are not referenced by the manifest).
    faces_in_every_frame: False writes the face list only into the first frame's PLY (later
        frames then hold vertices only and share it): about 3x smaller mesh folders, at the
        cost of later frames opening as point clouds in other tools.
    validate: run validate_capture on the written folder before it replaces anything.
    """
    folder = Path(folder)
    garment_frames = np.asarray(garment_frames, np.float64)
    num_frames = len(garment_frames)
    if body_rig is None and body_frames is None:
        raise ValueError("write_capture needs body_rig, body_frames or both")
    camera_names = [camera.name for camera in cameras]
    for name in camera_names:
        if name not in images:
            raise ValueError(f"no images for camera {name!r}")
        if len(images[name]) != num_frames:
            raise ValueError(f"camera {name!r} has {len(images[name])} images for {num_frames} garment frames")
    frames = range(frame_start, frame_start + num_frames)

    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.writing-", dir=folder.parent))
    try:
        paths = {"garment": "garment", "attachment": "garment/attachment.json"}
        (staging / "garment").mkdir()
        no_faces = np.zeros((0, 3), np.int64)
        for index, (frame, vertices) in enumerate(zip(frames, garment_frames)):
            faces = garment_faces if faces_in_every_frame or index == 0 else no_faces
            write_ply(staging / "garment" / frame_file_name(frame, ".ply"), vertices, faces)
        if garment_uv is not None:
            np.save(staging / "garment" / "uv.npy", np.asarray(garment_uv, np.float32), allow_pickle=False)
            paths["garment_uv"] = "garment/uv.npy"
        _write_json(staging / "garment" / "attachment.json", attachment.to_json())
        (staging / "body").mkdir()
        if body_rig is not None:
            _write_rig(staging / "body" / "rig.npz", body_rig)
            paths["body_rig"] = "body/rig.npz"
        if body_frames is not None:
            faces = body_faces if body_faces is not None else body_rig.faces
            for index, (frame, vertices) in enumerate(zip(frames, np.asarray(body_frames))):
                write_ply(staging / "body" / frame_file_name(frame, ".ply"), vertices,
                          faces if faces_in_every_frame or index == 0 else no_faces)
            paths["body_meshes"] = "body"
        if camera_names:        # none: a physics-only capture (tracked meshes, no images)
            _write_json(staging / "cameras.json", {"cameras": [camera.to_json() for camera in cameras]})
            _write_images(staging / "images", images, camera_names, frames, mask=False)
            paths.update(cameras="cameras.json", images="images")
        if masks is not None and camera_names:
            _write_images(staging / "masks", masks, camera_names, frames, mask=True)
            paths["masks"] = "masks"
        manifest = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "fps": float(fps),
            "frames": {"start": int(frame_start), "end": int(frame_start + num_frames - 1)},
            "upAxis": "Y",
            "metersPerUnit": 1,
            "cameras": camera_names,
            "paths": paths,
            "clips": [clip.to_json() for clip in clips],
        }
        if description:
            manifest["description"] = description
        if generator:
            manifest["generator"] = generator
        for relative, content in (extra_files or {}).items():
            target = staging / relative
            if Path(relative).is_absolute() or ".." in Path(relative).parts:
                raise ValueError(f"extra file {relative!r} must stay inside the capture folder")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(content.encode() if isinstance(content, str) else content)
        _write_json(staging / MANIFEST_NAME, manifest)
        if validate:
            problems = validate_capture(staging)
            if problems:
                raise CaptureError(problems[0].file, f"written capture does not validate: {problems[0].problem}"
                                   + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
        _replace_folder(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder


def _replace_folder(staging: Path, folder: Path) -> None:
    """Move `staging` to `folder`; an existing `folder` is kept aside until the move worked."""
    if not folder.exists():
        staging.rename(folder)
        return
    retired = Path(tempfile.mkdtemp(prefix=f".{folder.name}.old-", dir=folder.parent))
    retired.rmdir()
    folder.rename(retired)
    try:
        staging.rename(folder)
    except BaseException:
        retired.rename(folder)
        raise
    shutil.rmtree(retired, ignore_errors=True)


def _write_json(path: Path, value) -> None:
    path.write_text(json.dumps(value, indent=1, allow_nan=True) + "\n")


def _write_rig(path: Path, rig: BodyRig) -> None:
    if rig.local_transforms is None:
        raise ValueError("body_rig.local_transforms (N, J, 4, 4) is required in a capture")
    np.savez_compressed(
        path,
        rest_vertices=np.asarray(rig.rest_vertices, np.float32),
        faces=np.asarray(rig.faces, np.int32),
        uv=np.asarray(rig.uv, np.float32),
        joint_names=np.asarray(rig.joint_names, dtype="<U64"),
        parents=np.asarray(rig.parents, np.int32),
        bind_transforms=np.asarray(rig.bind_transforms, np.float64),
        rest_transforms=np.asarray(rig.rest_transforms, np.float64),
        skin_indices=np.asarray(rig.skin_indices, np.int32),
        skin_weights=np.asarray(rig.skin_weights, np.float32),
        local_transforms=np.asarray(rig.local_transforms, np.float64),
    )


def _write_images(root: Path, sources: Mapping[str, Sequence[ImageSource]], camera_names, frames, mask: bool):
    import cv2

    for name in camera_names:
        if name not in sources:
            raise ValueError(f"no {'masks' if mask else 'images'} for camera {name!r}")
        (root / name).mkdir(parents=True)
        for frame, source in zip(frames, sources[name]):
            target = root / name / frame_file_name(frame, ".png")
            if isinstance(source, (str, os.PathLike)):
                shutil.copyfile(source, target)
                continue
            image = np.asarray(source)
            if mask:
                image = np.where(image.astype(bool), 255, 0).astype(np.uint8) if image.dtype == bool else image
                if image.ndim == 3:
                    image = image[..., 0]
            elif image.ndim == 3:
                image = cv2.cvtColor(image, cv2.COLOR_RGB2BGR if image.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
            if image.dtype != np.uint8:
                raise ValueError(f"{target}: images must be uint8, got {image.dtype}")
            if not cv2.imwrite(str(target), image):
                raise OSError(f"could not write {target}")
