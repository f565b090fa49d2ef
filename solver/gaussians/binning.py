"""Tile binning: which 16x16 tiles each splat touches, and per-tile lists in depth order.

Order of work: global depth sort of the Gaussians -> per-Gaussian tile counts in that order ->
exclusive scan -> emit (tile id, Gaussian id) pairs -> *stable* radix sort on the tile id.
A stable sort on tile ids of pairs already emitted in depth order gives exactly the
"tile id | depth" key order, with 32-bit keys and only as many key bits as there are tiles.
"""

from __future__ import annotations

import warp as wp

# Hand-written or no backward here: skip generating Warp adjoints (faster builds).
wp.set_module_options({"enable_backward": False})

# Below this opacity a splat never passes the compositor's 1/255 alpha test anywhere.
ALPHA_MIN = 1.0 / 255.0


@wp.kernel
def tile_extents(
    means2d: wp.array(dtype=wp.vec2),
    covs2d: wp.array(dtype=wp.vec3),
    depths: wp.array(dtype=float),
    opacities: wp.array(dtype=float),
    near: float,
    tile_size: int,
    tiles_x: int,
    tiles_y: int,
    rects: wp.array(dtype=wp.vec4i),
    radii: wp.array(dtype=float),
    sort_depths: wp.array(dtype=float),
):
    i = wp.tid()
    rects[i] = wp.vec4i(0, 0, 0, 0)
    radii[i] = 0.0
    sort_depths[i] = 3.0e38
    depth = depths[i]
    o = opacities[i]
    m = means2d[i]
    cov = covs2d[i]
    if not (depth > near and o >= ALPHA_MIN):
        return
    det = cov[0] * cov[2] - cov[1] * cov[1]
    # Opacity-aware extent: outside the ellipse d^T conic d <= 2 ln(255 o) the splat's alpha is
    # below 1/255, so culling with it changes no pixel (the compositor would skip it anyway).
    # That ellipse's bounding box has half-widths sqrt(2 ln(255 o) cov_xx), ... (tighter than a
    # circle of the largest eigenvalue for elongated splats).
    level = 2.0 * wp.log(o / ALPHA_MIN)
    rx = wp.sqrt(level * cov[0]) + 1.0e-3
    ry = wp.sqrt(level * cov[2]) + 1.0e-3
    if not (wp.isfinite(rx) and wp.isfinite(ry) and wp.isfinite(m[0]) and wp.isfinite(m[1]) and det > 0.0):
        return
    ts = float(tile_size)
    # Clamp in float before converting so enormous splats cannot overflow int.
    x0 = int(wp.floor(wp.clamp((m[0] - rx) / ts, 0.0, float(tiles_x))))
    x1 = int(wp.floor(wp.clamp((m[0] + rx) / ts + 1.0, 0.0, float(tiles_x))))
    y0 = int(wp.floor(wp.clamp((m[1] - ry) / ts, 0.0, float(tiles_y))))
    y1 = int(wp.floor(wp.clamp((m[1] + ry) / ts + 1.0, 0.0, float(tiles_y))))
    if x1 <= x0 or y1 <= y0:
        return
    rects[i] = wp.vec4i(x0, y0, x1, y1)
    radii[i] = wp.max(rx, ry)
    sort_depths[i] = depth


@wp.kernel
def counts_in_order(
    order: wp.array(dtype=int),
    rects: wp.array(dtype=wp.vec4i),
    counts: wp.array(dtype=int),
):
    k = wp.tid()
    r = rects[order[k]]
    counts[k] = (r[2] - r[0]) * (r[3] - r[1])


@wp.kernel
def emit_intersections(
    order: wp.array(dtype=int),
    rects: wp.array(dtype=wp.vec4i),
    offsets: wp.array(dtype=int),
    tiles_x: int,
    tile_keys: wp.array(dtype=int),
    gaussian_ids: wp.array(dtype=int),
):
    k = wp.tid()
    g = order[k]
    r = rects[g]
    n = offsets[k]
    for ty in range(r[1], r[3]):
        for tx in range(r[0], r[2]):
            tile_keys[n] = ty * tiles_x + tx
            gaussian_ids[n] = g
            n += 1


@wp.kernel
def tile_ranges(
    tile_keys: wp.array(dtype=int),
    count: int,
    tile_start: wp.array(dtype=int),
    tile_end: wp.array(dtype=int),
):
    # Each run of equal keys in the sorted list is one tile's [start, end); separate start and
    # end arrays because the two ends of a run are found by different threads.
    k = wp.tid()
    tile = tile_keys[k]
    if k == 0 or tile_keys[k - 1] != tile:
        tile_start[tile] = k
    if k == count - 1 or tile_keys[k + 1] != tile:
        tile_end[tile] = k + 1


@wp.kernel
def iota(values: wp.array(dtype=int)):
    i = wp.tid()
    values[i] = i
