"""Per-Gaussian kernels: 3D -> 2D projection (EWA splatting), SH colour, opacity activation.

These run one thread per Gaussian with no loops that carry state, so their backward passes are
Warp's generated adjoints (``wp.launch(..., adjoint=True)``): exact and as fast as hand-written.
"""

from __future__ import annotations

import warp as wp

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2_0 = 1.0925484305920792
SH_C2_1 = -1.0925484305920792
SH_C2_2 = 0.31539156525252005
SH_C2_3 = -1.0925484305920792
SH_C2_4 = 0.5462742152960396
SH_C3_0 = -0.5900435899266435
SH_C3_1 = 2.890611442640554
SH_C3_2 = -0.4570457994644658
SH_C3_3 = 0.3731763325901154
SH_C3_4 = -0.4570457994644658
SH_C3_5 = 1.445305721320277
SH_C3_6 = -0.5900435899266435


@wp.func
def rotation_from_quat_wxyz(q: wp.vec4) -> wp.mat33:
    # Normalise here so the optimiser may move q freely; a zero q reads as the identity.
    q = q / wp.max(wp.length(q), 1.0e-12)
    w = q[0]
    x = q[1]
    y = q[2]
    z = q[3]
    return wp.mat33(
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


@wp.kernel
def project_gaussians(
    means: wp.array2d(dtype=float),
    quats: wp.array2d(dtype=float),
    log_scales: wp.array2d(dtype=float),
    world_to_cam: wp.mat33,
    cam_translation: wp.vec3,
    focal: wp.vec2,
    principal: wp.vec2,
    slope_limits: wp.vec4,
    near: float,
    dilation: float,
    means2d: wp.array(dtype=wp.vec2),
    covs2d: wp.array(dtype=wp.vec3),
    conics: wp.array(dtype=wp.vec3),
    depths: wp.array(dtype=float),
):
    i = wp.tid()
    mean = wp.vec3(means[i, 0], means[i, 1], means[i, 2])
    q = wp.vec4(quats[i, 0], quats[i, 1], quats[i, 2], quats[i, 3])
    scale = wp.vec3(wp.exp(log_scales[i, 0]), wp.exp(log_scales[i, 1]), wp.exp(log_scales[i, 2]))

    p = world_to_cam * mean + cam_translation
    # Clamp depth so Gaussians behind the camera give finite numbers; they are culled later.
    z = wp.max(p[2], near)
    inv_z = 1.0 / z
    means2d[i] = wp.vec2(focal[0] * p[0] * inv_z + principal[0], focal[1] * p[1] * inv_z + principal[1])
    depths[i] = p[2]

    # The affine (EWA) approximation degrades far off-axis; like 3DGS, evaluate the Jacobian at a
    # point clamped to a little beyond the view frustum so huge off-screen splats stay bounded.
    u = wp.clamp(p[0] * inv_z, -slope_limits[0], slope_limits[1])
    v = wp.clamp(p[1] * inv_z, -slope_limits[2], slope_limits[3])
    jac = wp.mat33(
        focal[0] * inv_z, 0.0, -focal[0] * u * inv_z,
        0.0, focal[1] * inv_z, -focal[1] * v * inv_z,
        0.0, 0.0, 0.0,
    )
    m = rotation_from_quat_wxyz(q) * wp.diag(scale)
    t = jac * world_to_cam * m
    cov = t * wp.transpose(t)
    # Low-pass dilation: every splat covers at least ~a pixel, which also keeps det > 0.
    a = cov[0, 0] + dilation
    b = cov[0, 1]
    c = cov[1, 1] + dilation
    covs2d[i] = wp.vec3(a, b, c)
    inv_det = 1.0 / wp.max(a * c - b * b, 1.0e-20)
    conics[i] = wp.vec3(c * inv_det, -b * inv_det, a * inv_det)


@wp.func
def sh_coeff(sh: wp.array3d(dtype=float), i: int, k: int) -> wp.vec3:
    return wp.vec3(sh[i, k, 0], sh[i, k, 1], sh[i, k, 2])


@wp.kernel
def shade_sh(
    means: wp.array2d(dtype=float),
    sh: wp.array3d(dtype=float),
    sh_degree: int,
    cam_center: wp.vec3,
    colors: wp.array(dtype=wp.vec3),
):
    i = wp.tid()
    d = wp.vec3(means[i, 0], means[i, 1], means[i, 2]) - cam_center
    d = d / wp.max(wp.length(d), 1.0e-12)
    x = d[0]
    y = d[1]
    z = d[2]
    rgb = SH_C0 * sh_coeff(sh, i, 0)
    if sh_degree > 0:
        rgb = rgb - SH_C1 * y * sh_coeff(sh, i, 1) + SH_C1 * z * sh_coeff(sh, i, 2) - SH_C1 * x * sh_coeff(sh, i, 3)
    if sh_degree > 1:
        xx = x * x
        yy = y * y
        zz = z * z
        rgb = (
            rgb
            + SH_C2_0 * x * y * sh_coeff(sh, i, 4)
            + SH_C2_1 * y * z * sh_coeff(sh, i, 5)
            + SH_C2_2 * (2.0 * zz - xx - yy) * sh_coeff(sh, i, 6)
            + SH_C2_3 * x * z * sh_coeff(sh, i, 7)
            + SH_C2_4 * (xx - yy) * sh_coeff(sh, i, 8)
        )
    if sh_degree > 2:
        xx = x * x
        yy = y * y
        zz = z * z
        rgb = (
            rgb
            + SH_C3_0 * y * (3.0 * xx - yy) * sh_coeff(sh, i, 9)
            + SH_C3_1 * x * y * z * sh_coeff(sh, i, 10)
            + SH_C3_2 * y * (4.0 * zz - xx - yy) * sh_coeff(sh, i, 11)
            + SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh_coeff(sh, i, 12)
            + SH_C3_4 * x * (4.0 * zz - xx - yy) * sh_coeff(sh, i, 13)
            + SH_C3_5 * z * (xx - yy) * sh_coeff(sh, i, 14)
            + SH_C3_6 * x * (xx - 3.0 * yy) * sh_coeff(sh, i, 15)
        )
    # The 3DGS offset: zero coefficients give mid-grey; negative light is clamped away.
    colors[i] = wp.vec3(wp.max(rgb[0] + 0.5, 0.0), wp.max(rgb[1] + 0.5, 0.0), wp.max(rgb[2] + 0.5, 0.0))


@wp.kernel
def activate_opacity(opacity_logits: wp.array(dtype=float), opacities: wp.array(dtype=float)):
    i = wp.tid()
    opacities[i] = 1.0 / (1.0 + wp.exp(-opacity_logits[i]))
