"""render() / render_backward(): project -> tile-bin -> sort -> rasterize, and back."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from . import binning, project, rasterize
from .camera import Camera
from .params import GaussianGrads, Gaussians

# Hand-written or no backward here: skip generating Warp adjoints (faster builds).
wp.set_module_options({"enable_backward": False})

TILE_SIZE = 16
# 3DGS's screen-space low-pass filter (pixels^2 added to the 2D covariance).
DILATION = 0.3
# The projection Jacobian is evaluated no further off-axis than this fraction beyond the image.
FRUSTUM_MARGIN = 0.3


@dataclass
class RenderResult:
    """Images are Warp arrays: ``color`` (H,W) vec3, ``alpha`` (H,W), ``depth`` (H,W)
    (coverage-normalised expected depth, 0 where empty). The rest is kept for the backward pass."""

    color: wp.array
    alpha: wp.array
    depth: wp.array
    gaussians: Gaussians
    camera: Camera
    sh_degree: int
    background: wp.vec3
    means2d: wp.array
    conics: wp.array
    colors: wp.array
    opacities: wp.array
    radii: wp.array
    tile_start: wp.array
    gaussian_ids: wp.array
    final_T: wp.array
    last_index: wp.array
    num_intersections: int

    def color_numpy(self) -> np.ndarray:
        return self.color.numpy().reshape(self.camera.height, self.camera.width, 3)

    def alpha_numpy(self) -> np.ndarray:
        return self.alpha.numpy()

    def depth_numpy(self) -> np.ndarray:
        return self.depth.numpy()

    @property
    def visible(self) -> np.ndarray:
        """Which Gaussians touched at least one tile (radius > 0)."""
        return self.radii.numpy() > 0.0


def _camera_inputs(camera: Camera):
    K = camera.K
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = camera.width, camera.height
    slope_limits = wp.vec4(
        (cx + FRUSTUM_MARGIN * w) / fx,
        (w - cx + FRUSTUM_MARGIN * w) / fx,
        (cy + FRUSTUM_MARGIN * h) / fy,
        (h - cy + FRUSTUM_MARGIN * h) / fy,
    )
    return [
        wp.mat33(*camera.R.reshape(-1).tolist()),
        wp.vec3(*camera.t.tolist()),
        wp.vec2(fx, fy),
        wp.vec2(cx, cy),
        slope_limits,
        float(camera.near),
        DILATION,
    ]


def _as_wp(a, dtype, shape, device):
    if isinstance(a, wp.array):
        return a
    return wp.array(np.ascontiguousarray(np.asarray(a, dtype=np.float32).reshape(shape)), dtype=dtype, device=device)


def _bin_tiles(means2d, covs2d, depths, opacities, near, tiles_x, tiles_y):
    """Per-tile splat lists in depth order: (radii, tile_start, tile_end, gaussian_ids, count)."""
    device = means2d.device
    n = means2d.shape[0]
    num_tiles = tiles_x * tiles_y
    # Sort buffers are twice the item count, as radix_sort_pairs requires.
    rects = wp.zeros(n, dtype=wp.vec4i, device=device)
    radii = wp.zeros(n, dtype=float, device=device)
    depth_keys = wp.zeros(max(2 * n, 2), dtype=float, device=device)
    order = wp.zeros(max(2 * n, 2), dtype=int, device=device)
    tile_start = wp.zeros(num_tiles, dtype=int, device=device)
    tile_end = wp.zeros(num_tiles, dtype=int, device=device)
    num_hits = 0
    if n > 0:
        wp.launch(
            binning.tile_extents, n,
            inputs=[means2d, covs2d, depths, opacities, float(near), TILE_SIZE, tiles_x, tiles_y],
            outputs=[rects, radii, depth_keys], device=device,
        )
        wp.launch(binning.iota, n, outputs=[order], device=device)
        wp.utils.radix_sort_pairs(depth_keys, order, n)
        counts = wp.zeros(n, dtype=int, device=device)
        wp.launch(binning.counts_in_order, n, inputs=[order, rects], outputs=[counts], device=device)
        offsets = wp.zeros(n, dtype=int, device=device)
        wp.utils.array_scan(counts, offsets, inclusive=False)
        # One host read per frame: the intersection count sizes the sort buffers.
        num_hits = int(offsets[n - 1 : n].numpy()[0] + counts[n - 1 : n].numpy()[0])
    tile_keys = wp.zeros(max(2 * num_hits, 2), dtype=int, device=device)
    gaussian_ids = wp.zeros(max(2 * num_hits, 2), dtype=int, device=device)
    if num_hits > 0:
        wp.launch(
            binning.emit_intersections, n,
            inputs=[order, rects, offsets, tiles_x], outputs=[tile_keys, gaussian_ids], device=device,
        )
        end_bit = max(int(num_tiles - 1).bit_length(), 1)
        wp.utils.radix_sort_pairs(tile_keys, gaussian_ids, num_hits, 0, end_bit)
        wp.launch(
            binning.tile_ranges, num_hits, inputs=[tile_keys, num_hits], outputs=[tile_start, tile_end], device=device
        )
    return radii, tile_start, tile_end, gaussian_ids, num_hits


def render(
    gaussians: Gaussians,
    camera: Camera,
    background=(0.0, 0.0, 0.0),
    sh_degree: int | None = None,
) -> RenderResult:
    """Render ``gaussians`` seen by ``camera`` on the Gaussians' device.

    ``sh_degree`` (default: all stored coefficients) lets training grow the degree gradually.
    """
    device = gaussians.device
    n = gaussians.count
    h, w = camera.height, camera.width
    degree = gaussians.sh_degree if sh_degree is None else min(int(sh_degree), gaussians.sh_degree)
    bg = wp.vec3(*[float(x) for x in background])
    tiles_x = (w + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (h + TILE_SIZE - 1) // TILE_SIZE
    num_tiles = tiles_x * tiles_y

    means2d = wp.zeros(n, dtype=wp.vec2, device=device)
    covs2d = wp.zeros(n, dtype=wp.vec3, device=device)
    conics = wp.zeros(n, dtype=wp.vec3, device=device)
    depths = wp.zeros(n, dtype=float, device=device)
    colors = wp.zeros(n, dtype=wp.vec3, device=device)
    opacities = wp.zeros(n, dtype=float, device=device)
    cam = _camera_inputs(camera)
    if n > 0:
        wp.launch(
            project.project_gaussians, n,
            inputs=[gaussians.means, gaussians.quats, gaussians.log_scales, *cam],
            outputs=[means2d, covs2d, conics, depths], device=device,
        )
        wp.launch(
            project.shade_sh, n,
            inputs=[gaussians.means, gaussians.sh, degree, wp.vec3(*camera.center.tolist())],
            outputs=[colors], device=device,
        )
        wp.launch(project.activate_opacity, n, inputs=[gaussians.opacity_logits], outputs=[opacities], device=device)

    radii, tile_start, tile_end, gaussian_ids, num_hits = _bin_tiles(
        means2d, covs2d, depths, opacities, camera.near, tiles_x, tiles_y
    )

    color = wp.zeros((h, w), dtype=wp.vec3, device=device)
    alpha = wp.zeros((h, w), dtype=float, device=device)
    depth = wp.zeros((h, w), dtype=float, device=device)
    final_T = wp.zeros((h, w), dtype=float, device=device)
    last_index = wp.zeros((h, w), dtype=int, device=device)
    wp.launch(
        rasterize.rasterize_forward, num_tiles * TILE_SIZE * TILE_SIZE,
        inputs=[tile_start, tile_end, gaussian_ids, means2d, conics, colors, opacities, depths, bg, TILE_SIZE, tiles_x],
        outputs=[color, alpha, depth, final_T, last_index], device=device,
    )
    return RenderResult(
        color=color, alpha=alpha, depth=depth, gaussians=gaussians, camera=camera, sh_degree=degree,
        background=bg, means2d=means2d, conics=conics, colors=colors, opacities=opacities, radii=radii,
        tile_start=tile_start, gaussian_ids=gaussian_ids, final_T=final_T, last_index=last_index,
        num_intersections=num_hits,
    )


@wp.kernel
def _zero_culled(
    radii: wp.array(dtype=float),
    d_means: wp.array2d(dtype=float),
    d_quats: wp.array2d(dtype=float),
    d_log_scales: wp.array2d(dtype=float),
    d_opacity_logits: wp.array(dtype=float),
    d_sh: wp.array3d(dtype=float),
    d_means2d: wp.array(dtype=wp.vec2),
):
    # A culled splat touches no pixel; its exact gradient is 0 even where the adjoint of a
    # degenerate projection (behind the camera, overflowing covariance) would say 0 * inf.
    i = wp.tid()
    if radii[i] > 0.0:
        return
    for j in range(3):
        d_means[i, j] = 0.0
        d_log_scales[i, j] = 0.0
    for j in range(4):
        d_quats[i, j] = 0.0
    d_opacity_logits[i] = 0.0
    for k in range(d_sh.shape[1]):
        for j in range(3):
            d_sh[i, k, j] = 0.0
    d_means2d[i] = wp.vec2(0.0)


def render_backward(result: RenderResult, dL_dcolor, dL_dalpha=None) -> GaussianGrads:
    """Gradients of a scalar loss L w.r.t. the Gaussian parameters, given dL/d(colour) (H,W,3)
    and optionally dL/d(alpha) (H,W); numpy or Warp arrays."""
    g = result.gaussians
    device = g.device
    n = g.count
    cam = result.camera
    h, w = cam.height, cam.width
    tiles_x = (w + TILE_SIZE - 1) // TILE_SIZE
    num_tiles = tiles_x * ((h + TILE_SIZE - 1) // TILE_SIZE)
    d_color = _as_wp(dL_dcolor, wp.vec3, (h, w, 3), device)
    d_alpha = wp.zeros((h, w), dtype=float, device=device) if dL_dalpha is None else _as_wp(dL_dalpha, float, (h, w), device)

    d_means2d = wp.zeros(n, dtype=wp.vec2, device=device)
    d_conics = wp.zeros(n, dtype=wp.vec3, device=device)
    d_colors = wp.zeros(n, dtype=wp.vec3, device=device)
    d_opacities = wp.zeros(n, dtype=float, device=device)
    grads = GaussianGrads(
        means=wp.zeros_like(g.means), quats=wp.zeros_like(g.quats), log_scales=wp.zeros_like(g.log_scales),
        opacity_logits=wp.zeros_like(g.opacity_logits), sh=wp.zeros_like(g.sh), means2d=d_means2d,
    )
    if n == 0:
        return grads
    if result.num_intersections > 0:
        wp.launch(
            rasterize.rasterize_backward, num_tiles * TILE_SIZE * TILE_SIZE,
            inputs=[
                result.tile_start, result.gaussian_ids, result.means2d, result.conics, result.colors,
                result.opacities, result.background, TILE_SIZE, tiles_x, result.final_T, result.last_index,
                d_color, d_alpha,
            ],
            outputs=[d_means2d, d_conics, d_colors, d_opacities], device=device,
        )

    # Per-Gaussian stages: Warp's adjoints (each replays its forward internally).
    cam_in = _camera_inputs(cam)
    scratch = [wp.zeros(n, dtype=wp.vec2, device=device), wp.zeros(n, dtype=wp.vec3, device=device),
               wp.zeros(n, dtype=wp.vec3, device=device), wp.zeros(n, dtype=float, device=device)]
    wp.launch(
        project.project_gaussians, n,
        inputs=[g.means, g.quats, g.log_scales, *cam_in],
        outputs=scratch,
        adj_inputs=[grads.means, grads.quats, grads.log_scales] + [None] * len(cam_in),
        adj_outputs=[d_means2d, wp.zeros(n, dtype=wp.vec3, device=device), d_conics, wp.zeros(n, dtype=float, device=device)],
        adjoint=True, device=device,
    )
    wp.launch(
        project.shade_sh, n,
        inputs=[g.means, g.sh, result.sh_degree, wp.vec3(*cam.center.tolist())],
        outputs=[wp.zeros(n, dtype=wp.vec3, device=device)],
        adj_inputs=[grads.means, grads.sh, None, None],
        adj_outputs=[d_colors],
        adjoint=True, device=device,
    )
    wp.launch(
        project.activate_opacity, n,
        inputs=[g.opacity_logits], outputs=[wp.zeros(n, dtype=float, device=device)],
        adj_inputs=[grads.opacity_logits], adj_outputs=[d_opacities],
        adjoint=True, device=device,
    )
    wp.launch(
        _zero_culled, n,
        inputs=[result.radii, grads.means, grads.quats, grads.log_scales, grads.opacity_logits, grads.sh, d_means2d],
        device=device,
    )
    return grads
