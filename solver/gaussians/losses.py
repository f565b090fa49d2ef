"""Image losses with their gradients (numpy, float64 internally; images (H,W,C) in [0,1]).

SSIM is the windowed one of Wang et al. with an 11x11 Gaussian window (sigma 1.5), zero-padded
"same" filtering and the mean over all pixels and channels, as 3DGS trains with.
"""

from __future__ import annotations

import numpy as np

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2


def gaussian_window(size: int = 11, sigma: float = 1.5) -> np.ndarray:
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    w = np.exp(-(x**2) / (2 * sigma**2))
    return w / w.sum()


def _filter(img: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Separable zero-padded 'same' filtering along the two image axes. The window is
    symmetric, so this linear map is its own transpose (used by the SSIM gradient)."""
    r = len(w) // 2
    h, wd = img.shape[:2]
    pad = np.pad(img, ((r, r), (0, 0)) + ((0, 0),) * (img.ndim - 2))
    out = sum(w[k] * pad[k : k + h] for k in range(len(w)))
    pad = np.pad(out, ((0, 0), (r, r)) + ((0, 0),) * (img.ndim - 2))
    return sum(w[k] * pad[:, k : k + wd] for k in range(len(w)))


def _as3(img):
    img = np.asarray(img, dtype=np.float64)
    return img[..., None] if img.ndim == 2 else img


def ssim(x, y, window: int = 11, sigma: float = 1.5, return_grad: bool = False):
    """Mean SSIM of ``x`` against ``y``; with ``return_grad`` also d(SSIM)/dx."""
    squeeze = np.ndim(x) == 2
    x, y = _as3(x), _as3(y)
    w = gaussian_window(window, sigma)
    mx, my = _filter(x, w), _filter(y, w)
    sxx = _filter(x * x, w) - mx * mx
    syy = _filter(y * y, w) - my * my
    sxy = _filter(x * y, w) - mx * my
    n1 = 2 * mx * my + SSIM_C1
    n2 = 2 * sxy + SSIM_C2
    d1 = mx * mx + my * my + SSIM_C1
    d2 = sxx + syy + SSIM_C2
    smap = n1 * n2 / (d1 * d2)
    value = float(smap.mean())
    if not return_grad:
        return value
    scale = 1.0 / smap.size
    # Partials of the SSIM map w.r.t. the local statistics of x.
    d_mx = (2 * my * n2 / (d1 * d2) - smap * 2 * mx / d1) * scale
    d_sxx = -smap / d2 * scale
    d_sxy = 2 * n1 / (d1 * d2) * scale
    # sxx = E[x^2] - mx^2 and sxy = E[xy] - mx my also depend on mx.
    grad = _filter(d_mx - 2 * mx * d_sxx - my * d_sxy, w) + 2 * x * _filter(d_sxx, w) + y * _filter(d_sxy, w)
    return value, (grad[..., 0] if squeeze else grad)


def l1(x, y, return_grad: bool = False):
    x = np.asarray(x, dtype=np.float64)
    diff = x - np.asarray(y, dtype=np.float64)
    value = float(np.abs(diff).mean())
    if not return_grad:
        return value
    return value, np.sign(diff) / diff.size


def photometric_loss(x, y, ssim_weight: float = 0.2, return_grad: bool = False):
    """(1 - w) L1 + w (1 - SSIM), w = 0.2 as in 3DGS; with ``return_grad`` also dL/dx."""
    if not return_grad:
        return (1 - ssim_weight) * l1(x, y) + ssim_weight * (1 - ssim(x, y))
    lv, lg = l1(x, y, True)
    sv, sg = ssim(x, y, return_grad=True)
    return (1 - ssim_weight) * lv + ssim_weight * (1 - sv), (1 - ssim_weight) * lg - ssim_weight * sg


def psnr(x, y, mask=None, max_value: float = 1.0) -> float:
    """PSNR in dB; with ``mask`` (H,W) only the masked pixels count."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    err = (x - y) ** 2
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        err = err[m]
    mse = float(err.mean()) if err.size else 0.0
    return float("inf") if mse == 0.0 else 10.0 * np.log10(max_value**2 / mse)
