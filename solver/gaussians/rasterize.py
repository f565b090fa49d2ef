"""Per-pixel compositing of the depth-sorted splats of the pixel's tile, and its adjoint.

Forward (front to back): alpha_i = min(0.99, o_i exp(-0.5 d^T conic_i d)), skipped below 1/255;
C = sum_i c_i alpha_i T_i + T_final * background, T_{i+1} = T_i (1 - alpha_i); a pixel stops
before the splat that would take T below 1e-4.

Backward walks each pixel's list from its last contributor back to the front, rebuilding T_i by
division (alpha <= 0.99 keeps that stable) and the colour of everything behind splat i, so it
needs only T_final and the last index from the forward pass.
"""

from __future__ import annotations

import warp as wp

# Hand-written or no backward here: skip generating Warp adjoints (faster builds).
wp.set_module_options({"enable_backward": False})

ALPHA_MIN = 1.0 / 255.0
# Beyond this falloff exponent even an opaque splat is below ALPHA_MIN (ln 255 = 5.5413), so
# most of a tile's list is rejected without evaluating exp.
POWER_MAX = 5.5413
ALPHA_MAX = 0.99
T_MIN = 1.0e-4


@wp.func
def tile_pixel(tid: int, tile_size: int, tiles_x: int) -> wp.vec3i:
    # Threads are numbered tile by tile, so a GPU block (or a run of CPU iterations) works on
    # one tile and every thread of it reads the same splat list. Returns (tile, px, py).
    per_tile = tile_size * tile_size
    tile = tid / per_tile
    local = tid - tile * per_tile
    px = (tile % tiles_x) * tile_size + local % tile_size
    py = (tile / tiles_x) * tile_size + local / tile_size
    return wp.vec3i(tile, px, py)


@wp.func
def splat_power(conic: wp.vec3, d: wp.vec2) -> float:
    # d = pixel - mean; the Gaussian's falloff is exp(-power).
    return 0.5 * (conic[0] * d[0] * d[0] + conic[2] * d[1] * d[1]) + conic[1] * d[0] * d[1]


@wp.kernel
def rasterize_forward(
    tile_start: wp.array(dtype=int),
    tile_end: wp.array(dtype=int),
    gaussian_ids: wp.array(dtype=int),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    depths: wp.array(dtype=float),
    background: wp.vec3,
    tile_size: int,
    tiles_x: int,
    out_color: wp.array2d(dtype=wp.vec3),
    out_alpha: wp.array2d(dtype=float),
    out_depth: wp.array2d(dtype=float),
    final_T: wp.array2d(dtype=float),
    last_index: wp.array2d(dtype=int),
):
    where = tile_pixel(wp.tid(), tile_size, tiles_x)
    tile = where[0]
    px = where[1]
    py = where[2]
    if px >= out_alpha.shape[1] or py >= out_alpha.shape[0]:
        return  # padding of the last tile column/row
    start = tile_start[tile]
    end = tile_end[tile]
    pix = wp.vec2(float(px), float(py))
    T = float(1.0)
    color = wp.vec3(0.0)
    depth = float(0.0)
    last = start
    for k in range(start, end):
        g = gaussian_ids[k]
        power = splat_power(conics[g], pix - means2d[g])
        if power < 0.0 or power > POWER_MAX:
            continue
        alpha = wp.min(ALPHA_MAX, opacities[g] * wp.exp(-power))
        if alpha < ALPHA_MIN:
            continue
        next_T = T * (1.0 - alpha)
        if next_T < T_MIN:
            break
        w = alpha * T
        color += w * colors[g]
        depth += w * depths[g]
        T = next_T
        last = k + 1
    out_color[py, px] = color + T * background
    out_alpha[py, px] = 1.0 - T
    # Expected depth of what is visible (normalised by coverage), 0 where nothing is.
    out_depth[py, px] = wp.where(T < 1.0, depth / wp.max(1.0 - T, 1.0e-12), 0.0)
    final_T[py, px] = T
    last_index[py, px] = last


@wp.kernel
def rasterize_backward(
    tile_start: wp.array(dtype=int),
    gaussian_ids: wp.array(dtype=int),
    means2d: wp.array(dtype=wp.vec2),
    conics: wp.array(dtype=wp.vec3),
    colors: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    background: wp.vec3,
    tile_size: int,
    tiles_x: int,
    final_T: wp.array2d(dtype=float),
    last_index: wp.array2d(dtype=int),
    d_out_color: wp.array2d(dtype=wp.vec3),
    d_out_alpha: wp.array2d(dtype=float),
    d_means2d: wp.array(dtype=wp.vec2),
    d_conics: wp.array(dtype=wp.vec3),
    d_colors: wp.array(dtype=wp.vec3),
    d_opacities: wp.array(dtype=float),
):
    where = tile_pixel(wp.tid(), tile_size, tiles_x)
    tile = where[0]
    px = where[1]
    py = where[2]
    if px >= final_T.shape[1] or py >= final_T.shape[0]:
        return  # padding of the last tile column/row
    start = tile_start[tile]
    pix = wp.vec2(float(px), float(py))
    T_final = final_T[py, px]
    dC = d_out_color[py, px]
    dA = d_out_alpha[py, px]
    T = T_final
    # Colour composited behind the current splat (later splats and the background).
    behind = T_final * background
    k = last_index[py, px] - 1
    while k >= start:
        g = gaussian_ids[k]
        k -= 1
        d = pix - means2d[g]
        conic = conics[g]
        power = splat_power(conic, d)
        if power < 0.0 or power > POWER_MAX:
            continue
        falloff = wp.exp(-power)
        o = opacities[g]
        raw_alpha = o * falloff
        alpha = wp.min(ALPHA_MAX, raw_alpha)
        if alpha < ALPHA_MIN:
            continue
        one_minus = 1.0 - alpha
        T = T / one_minus  # transmittance in front of splat g
        c = colors[g]
        w = alpha * T
        wp.atomic_add(d_colors, g, w * dC)
        d_alpha = wp.dot(dC, T * c - behind / one_minus) + dA * T_final / one_minus
        behind += w * c
        if raw_alpha > ALPHA_MAX:
            continue  # clamped: alpha does not depend on this splat's parameters here
        wp.atomic_add(d_opacities, g, d_alpha * falloff)
        d_power = -d_alpha * raw_alpha
        wp.atomic_add(d_conics, g, d_power * wp.vec3(0.5 * d[0] * d[0], d[0] * d[1], 0.5 * d[1] * d[1]))
        # d = pix - mean, so d(power)/d(mean) = -(conic d).
        wp.atomic_add(
            d_means2d, g, -d_power * wp.vec2(conic[0] * d[0] + conic[1] * d[1], conic[1] * d[0] + conic[2] * d[1])
        )
