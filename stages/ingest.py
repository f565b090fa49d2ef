"""Stage `ingest`: validate a capture folder and normalise it into arrays for the other stages.

Downstream stages read only this stage's output (never the capture folder), so their keys
depend on the capture's content through one digest, and a capture edit that changes nothing
normalised (a re-saved PNG with the same pixels) stops here.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pipeline.stage import InputError, ProjectPath, Stage, StageOutput, register

ARRAYS = "capture.npz"
IMAGES = "images.npz"
SUMMARY = "capture.json"


@dataclass(frozen=True)
class IngestParams:
    path: str = "capture"


@register
class Ingest(Stage):
    name = "ingest"
    version = 2
    Params = IngestParams
    config_table = "capture"
    outputs = (ARRAYS, IMAGES, SUMMARY)
    description = "validate the capture and normalise it to arrays"

    @classmethod
    def needs(cls, params, project):
        if "synth" in project.stages:
            return {"capture": StageOutput("synth")}
        return {"capture": ProjectPath(params.path)}

    def run(self, ctx):
        import numpy as np

        from stages.capture.format import CaptureError, load_capture

        root = ctx.input("capture")
        if (root / "capture").is_dir() and not (root / "capture.json").exists():
            root = root / "capture"          # the synth stage publishes <out>/capture/
        try:
            self._normalise(ctx, load_capture(root))
        except CaptureError as exc:
            raise InputError(f"invalid capture: {exc}") from None

    def _normalise(self, ctx, capture):
        import numpy as np

        cams = list(capture.cameras.values())
        arrays = {
            "fps": np.float64(capture.fps),
            "frame_range": np.array([capture.frame_start, capture.frame_end], np.int64),
            "camera_names": np.array([c.name for c in cams], dtype="U64"),
            "camera_K": np.array([c.K for c in cams], np.float64).reshape(-1, 3, 3),
            "camera_R": np.array([c.R for c in cams], np.float64).reshape(-1, 3, 3),
            "camera_t": np.array([c.t for c in cams], np.float64).reshape(-1, 3),
            "camera_size": np.array([[c.width, c.height] for c in cams], np.int64).reshape(-1, 2),
            "garment_frames": capture.garment_frames.astype(np.float64),
            "garment_faces": capture.garment_faces.astype(np.int64),
            "attach_vertex_ids": capture.attachment.vertex_ids.astype(np.int64),
            "attach_body_faces": capture.attachment.body_faces.astype(np.int64),
            "attach_barycentric": capture.attachment.barycentric.astype(np.float64),
            "attach_normal_offset": capture.attachment.normal_offset.astype(np.float64),
            "body_faces": capture.body_faces.astype(np.int64),
        }
        if capture.garment_uv is not None:
            arrays["garment_uv"] = capture.garment_uv.astype(np.float64)
        if capture.body_frames is not None:
            arrays["body_frames"] = capture.body_frames.astype(np.float64)
        rig = capture.body_rig
        if rig is not None:
            for field in ("rest_vertices", "faces", "uv", "joint_names", "parents", "bind_transforms",
                          "rest_transforms", "skin_indices", "skin_weights", "local_transforms"):
                value = getattr(rig, field)
                if value is not None:
                    arrays[f"rig_{field}"] = value
        _save_npz(ctx.out / ARRAYS, arrays)

        frames = capture.frames
        images, masks = [], []
        for ci, cam in enumerate(cams):
            images.append(np.stack([capture.read_image(cam.name, f)[..., :3] for f in frames]))
            if capture.mask_paths is not None:
                masks.append(np.stack([capture.read_mask(cam.name, f) for f in frames]))
            ctx.progress(ci + 1, len(cams), f"images of {cam.name}")
        # a physics-only capture (no cameras) has no images: an empty array, refused by the
        # appearance stages with a message (Ingested.require_cameras)
        image_arrays = {"images": np.stack(images) if images else np.zeros((0, len(frames), 0, 0, 3), np.uint8)}
        if masks:
            image_arrays["masks"] = np.stack(masks)
        _save_npz(ctx.out / IMAGES, image_arrays, compressed=True)

        summary = {
            "fps": capture.fps,
            "frames": [capture.frame_start, capture.frame_end],
            "clips": [c.to_json() for c in capture.clips],
            "cameras": [c.name for c in cams],
            "garment_vertices": int(capture.garment_frames.shape[1]),
            "garment_faces": int(len(capture.garment_faces)),
            "body_faces": int(len(capture.body_faces)),
            "body": "rig" if rig is not None else "meshes",
            "up_axis": capture.up_axis,
            "meters_per_unit": capture.meters_per_unit,
        }
        (ctx.out / SUMMARY).write_text(json.dumps(summary, indent=2))
        ctx.record(garment_vertices=summary["garment_vertices"], cameras=len(cams),
                   frames=int(len(frames)))


def _save_npz(path: Path, arrays: dict, compressed: bool = False) -> None:
    from stages.npz import save_npz

    save_npz(path, arrays, compressed)


@dataclass
class Ingested:
    """The normalised capture as downstream stages see it."""

    arrays: dict
    summary: dict
    folder: Path

    def __getitem__(self, key):
        return self.arrays[key]

    def get(self, key, default=None):
        return self.arrays.get(key, default)

    @property
    def fps(self) -> float:
        return float(self.arrays["fps"])

    def clip(self, name: str) -> dict:
        for clip in self.summary["clips"]:
            if clip["name"] == name:
                return clip
        raise InputError(f"capture has no clip {name!r} (clips: "
                         f"{', '.join(c['name'] for c in self.summary['clips'])})")

    def clip_slice(self, name: str) -> slice:
        clip = self.clip(name)
        first = int(self.arrays["frame_range"][0])
        return slice(clip["start"] - first, clip["end"] - first + 1)

    @property
    def has_cameras(self) -> bool:
        return len(self.arrays["camera_names"]) > 0

    def require_cameras(self, stage: str) -> None:
        """Appearance stages need images: a physics-only capture stops them with a clear message."""
        if not self.has_cameras:
            raise InputError(f"[{stage}] the capture is physics-only (capture.json lists no cameras): it has no "
                             f"images to fit or judge appearance with. Build the physics targets only, e.g. "
                             f"`avatarbake build eval_physics` or `avatarbake build simulate`")

    def images(self):
        import numpy as np

        with np.load(self.folder / IMAGES, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}


def load_ingested(folder: Path) -> Ingested:
    import numpy as np

    with np.load(folder / ARRAYS, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    summary = json.loads((folder / SUMMARY).read_text())
    return Ingested(arrays, summary, folder)
