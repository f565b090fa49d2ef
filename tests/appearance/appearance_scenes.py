"""Helpers shared by the appearance tests, in a module of their own: `from conftest import`
resolves to whichever conftest.py was imported first when several test folders run together."""
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def combined(scene, frames):
    body = scene.body_frames[frames]
    garment = scene.kinematic_garment_frames()[frames]
    faces = np.concatenate([scene.body.faces, scene.garment.faces + body.shape[1]])
    return np.concatenate([body, garment], axis=1), faces
