"""Differentiable Gaussian splatting in Warp: mesh binding, rasterizer, losses, Adam."""

from .binding import BoundGaussians, BoundGrads, bind_to_mesh, bind_to_mesh_backward
from .camera import Camera
from .losses import l1, photometric_loss, psnr, ssim
from .optim import Adam
from .params import GaussianGrads, Gaussians, num_sh_coeffs, rgb_to_sh_dc, sh_degree_from_coeffs
from .render import RenderResult, render, render_backward

__all__ = [
    "Adam",
    "bind_to_mesh",
    "bind_to_mesh_backward",
    "BoundGaussians",
    "BoundGrads",
    "Camera",
    "GaussianGrads",
    "Gaussians",
    "l1",
    "num_sh_coeffs",
    "photometric_loss",
    "psnr",
    "render",
    "render_backward",
    "RenderResult",
    "rgb_to_sh_dc",
    "sh_degree_from_coeffs",
    "ssim",
]
