"""P2G of the element particles: their normal-column stress, and optionally their momentum
(Jiang et al. 2017 give them mass; see SolverConfig.element_momentum)."""

import warp as wp

from .kernels import APIC_SCALE, atomic_add_vec4, bspline_weights, mark_stencil_blocks, stencil_base, stencil_node, xyzw


@wp.func
def element_velocity_gradient(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, v0: wp.vec3, v1: wp.vec3, v2: wp.vec3) -> wp.mat33:
    """In-plane velocity gradient of the linear (FEM) field through the three vertices."""
    e1 = x1 - x0
    e2 = x2 - x0
    n = wp.cross(e1, e2)
    ln = wp.length(n)
    if ln < 1.0e-12:
        return wp.mat33(0.0)  # collapsed triangle: no plane to take a gradient in
    frame = wp.matrix_from_cols(e1, e2, n / ln)
    dv = wp.matrix_from_cols(v1 - v0, v2 - v0, wp.vec3(0.0))
    return dv * wp.inverse(frame)


@wp.kernel
def p2g_elements(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    n_verts: int,
    elem_x: wp.array(dtype=wp.vec3),
    elem_v: wp.array(dtype=wp.vec3),
    elem_mass: wp.array(dtype=float),
    d3: wp.array(dtype=wp.vec3),
    normal_stress: wp.array(dtype=wp.vec3),
    carry_momentum: int,
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    dt: float,
    n_tris: int,
    lanes: int,
    block_dims: wp.vec3i,
    grid_mv: wp.array(dtype=wp.vec4),
    block_flags: wp.array(dtype=int),
):
    """Each element particle adds -dt dPsi/dd3 (grad w . d3) to its stencil nodes' momentum and,
    with carry_momentum, the APIC transfer of its mass, vertex-mean velocity and FEM velocity
    gradient (one float4 atomic per node for all of it: grid_mv is momentum xyz, mass w), and
    flags the node blocks it writes.

    The element momentum gives every node in an element's stress stencil inertia, so the
    normal-column stress never acts on a node that only a far vertex's B-spline tail reaches. The
    affine part keeps the transfer from damping linear velocity fields (a PIC element would add a
    dt-dependent viscosity).
    """
    tid = wp.tid()
    e = tid // lanes
    lane = tid - e * lanes
    b = e // n_tris
    m = float(0.0)
    ve = wp.vec3(0.0)
    c = wp.mat33(0.0)
    if carry_momentum != 0:
        f = faces[e - b * n_tris]
        i0 = b * n_verts + f[0]
        i1 = b * n_verts + f[1]
        i2 = b * n_verts + f[2]
        c = element_velocity_gradient(x[i0], x[i1], x[i2], v[i0], v[i1], v[i2])
        m = elem_mass[e]
        ve = elem_v[e]
    local = (elem_x[e] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    s = normal_stress[e] * (-dt * APIC_SCALE / (dx * dx))
    normal = d3[e]
    mark_stencil_blocks(block_flags, b, base, dims, block_dims, lane, lanes)
    for q in range(lane, 27, lanes):
        n, w, dpos = stencil_node(b, base, fx, wts, q, dims, dx)
        if n >= 0:
            atomic_add_vec4(grid_mv, n, xyzw((w * m) * (ve + c * dpos) + (w * wp.dot(normal, dpos)) * s, w * m))
