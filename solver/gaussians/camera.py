"""Pinhole camera in the OpenCV convention (x right, y down, z forward).

Pixel centres sit at integer pixel coordinates, as in OpenCV's K: the centre of the top-left
pixel is (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Camera:
    """Intrinsics ``K`` (3x3), world->camera rotation ``R`` (3x3) and translation ``t`` (3,).

    A world point X maps to camera coordinates ``R @ X + t``. ``near`` culls Gaussians whose
    centre is closer than it (or behind the camera).
    """

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    near: float = 0.01

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.R = np.asarray(self.R, dtype=np.float64).reshape(3, 3)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(3)
        self.width = int(self.width)
        self.height = int(self.height)

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates (-R^T t)."""
        return -self.R.T @ self.t

    @staticmethod
    def look_at(eye, target, up, fx, fy, width, height, cx=None, cy=None, near=0.01) -> "Camera":
        """A camera at ``eye`` looking at ``target``; ``up`` is the world's up (image y points away from it)."""
        eye = np.asarray(eye, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, np.asarray(up, dtype=np.float64))
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        R = np.stack([right, down, forward])  # rows: camera axes in world coordinates
        t = -R @ eye
        cx = (width - 1) * 0.5 if cx is None else cx
        cy = (height - 1) * 0.5 if cy is None else cy
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return Camera(K=K, R=R, t=t, width=width, height=height, near=near)
