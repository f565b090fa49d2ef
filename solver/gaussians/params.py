"""Gaussian parameter containers (Warp arrays, float32, one row per Gaussian).

Layout (the 3DGS .ply conventions): ``means`` (N,3) world positions; ``quats`` (N,4) rotation
quaternions w,x,y,z, not necessarily unit (the renderer normalises them); ``log_scales`` (N,3);
``opacity_logits`` (N,) (opacity = sigmoid); ``sh`` (N,K,3) with K = (degree+1)^2 spherical
harmonics coefficients per colour channel, colour = SH(dir) + 0.5 clamped at 0.
Plain float arrays (not vec3) so Adam, numpy and USD code see the same flat memory.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import warp as wp

SH_C0 = 0.28209479177387814


def num_sh_coeffs(degree: int) -> int:
    return (degree + 1) ** 2


def sh_degree_from_coeffs(k: int) -> int:
    degree = int(round(np.sqrt(k))) - 1
    if num_sh_coeffs(degree) != k or not 0 <= degree <= 3:
        raise ValueError(f"SH coefficient count {k} is not (d+1)^2 for a degree d in 0..3")
    return degree


def rgb_to_sh_dc(rgb):
    """The degree-0 coefficient that makes a Gaussian's colour ``rgb`` from every direction."""
    return (np.asarray(rgb, dtype=np.float64) - 0.5) / SH_C0


@dataclass
class Gaussians:
    means: wp.array
    quats: wp.array
    log_scales: wp.array
    opacity_logits: wp.array
    sh: wp.array

    @property
    def count(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_coeffs(self.sh.shape[1])

    @property
    def device(self):
        return self.means.device

    @staticmethod
    def from_numpy(means, quats, log_scales, opacity_logits, sh, device=None) -> "Gaussians":
        means = np.asarray(means, dtype=np.float32).reshape(-1, 3)
        n = means.shape[0]
        sh = np.asarray(sh, dtype=np.float32)
        if sh.ndim == 2:
            sh = sh.reshape(n, -1, 3)
        sh_degree_from_coeffs(sh.shape[1])

        def arr(a, shape):
            return wp.array(np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(shape)), dtype=float, device=device)

        return Gaussians(
            means=arr(means, (n, 3)),
            quats=arr(quats, (n, 4)),
            log_scales=arr(log_scales, (n, 3)),
            opacity_logits=arr(opacity_logits, (n,)),
            sh=arr(sh, sh.shape),
        )

    @staticmethod
    def zeros(n: int, sh_degree: int = 0, device=None) -> "Gaussians":
        k = num_sh_coeffs(sh_degree)
        return Gaussians(
            means=wp.zeros((n, 3), dtype=float, device=device),
            quats=wp.zeros((n, 4), dtype=float, device=device),
            log_scales=wp.zeros((n, 3), dtype=float, device=device),
            opacity_logits=wp.zeros(n, dtype=float, device=device),
            sh=wp.zeros((n, k, 3), dtype=float, device=device),
        )

    def arrays(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def trainable(self) -> dict:
        """All parameter arrays (every one is a float array), e.g. for :class:`Adam`."""
        return self.arrays()

    def numpy(self) -> dict:
        return {name: a.numpy() for name, a in self.arrays().items()}

    def copy(self) -> "Gaussians":
        return Gaussians(**{name: wp.clone(a) for name, a in self.arrays().items()})


@dataclass
class GaussianGrads:
    """Gradients with the same shapes as :class:`Gaussians`, plus ``means2d`` (N,2): the
    gradient w.r.t. the projected pixel centre, which densification heuristics use."""

    means: wp.array
    quats: wp.array
    log_scales: wp.array
    opacity_logits: wp.array
    sh: wp.array
    means2d: wp.array

    def numpy(self) -> dict:
        return {f.name: getattr(self, f.name).numpy() for f in fields(self)}
