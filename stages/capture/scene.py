"""The synthetic scene a generated capture is made from: body + garment + clip motions.

`make_scene` puts the mannequin, a garment and one motion per clip on one global frame axis.
Every motion starts at the bind pose, so each clip's garment can start from the garment rest
shape (draped on the bind pose) at the clip's first frame. The ground-truth cloth simulation
(groundtruth_newton.py) turns `scene.body_frames` + `scene.garment` into tracked garment
frames; the renderer (blender_render.py) turns them into images; `write_capture` stores it all.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .format import Clip
from .garments import Garment, garment_skin_weights, make_garment
from .mannequin import Mannequin, make_mannequin
from .motions import make_motion
from .skinning import skin_vertices, skinning_matrices, world_transforms


@dataclasses.dataclass
class SyntheticScene:
    body: Mannequin
    garment: Garment
    clips: list[Clip]
    fps: float
    local_transforms: np.ndarray  # (N, J, 4, 4) joint local transforms, all clips
    body_frames: np.ndarray  # (N, Vb, 3) posed body vertices
    motion_params: dict  # clip name -> the motion's parameters

    @property
    def num_frames(self) -> int:
        return len(self.local_transforms)

    def clip_frames(self, name: str) -> slice:
        clip = next(c for c in self.clips if c.name == name)
        return slice(clip.start, clip.end + 1)

    def rig(self):
        return self.body.rig(self.local_transforms)

    def kinematic_garment_frames(self) -> np.ndarray:
        """(N, Vg, 3) the garment glued to the body by skinning — a stand-in for previews and
        tests only, never ground truth (that must come from an independent cloth simulator)."""
        indices, weights = garment_skin_weights(self.garment, self.body)
        world = world_transforms(self.local_transforms, self.body.parents)
        return skin_vertices(self.garment.vertices, indices, weights, skinning_matrices(world, self.body.bind_transforms))


def make_scene(garment: str = "skirt", clips=(("train", "walk"), ("test", "spin")), frames_per_clip: int = 48,
               fps: float = 25.0, variant: str = "default", garment_resolution: float = 1.0,
               motion_params: dict | None = None) -> SyntheticScene:
    """Body, garment and concatenated clip motions (train 0..47, test 48..95 by default).

    clips: (clip name, motion name) pairs in order; motion_params: clip name -> keyword
    arguments for make_motion (e.g. {"test": {"turns_per_second": 2.0}}).
    """
    body = make_mannequin(variant)
    cloth = make_garment(garment, body, resolution=garment_resolution)
    motion_params = motion_params or {}
    pieces, clip_list, used = [], [], {}
    for index, (clip_name, motion_name) in enumerate(clips):
        motion = make_motion(motion_name, frames_per_clip, fps, rest_local=body.rest_transforms,
                             **motion_params.get(clip_name, {}))
        start = index * frames_per_clip
        clip_list.append(Clip(clip_name, start, start + frames_per_clip - 1, motion_name))
        pieces.append(motion.local_transforms)
        used[clip_name] = dict(motion.params, motion=motion_name)
    local = np.concatenate(pieces)
    return SyntheticScene(body, cloth, clip_list, float(fps), local, body.pose(local), used)
