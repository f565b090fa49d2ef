"""Optional momentum of element particles (Jiang et al. 2017 give them mass; see SolverConfig)."""

import warp as wp

from .kernels import bspline_weights, node_index, stencil_base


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
def p2g_element_momentum(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    n_verts: int,
    elem_x: wp.array(dtype=wp.vec3),
    elem_v: wp.array(dtype=wp.vec3),
    elem_mass: wp.array(dtype=float),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    n_tris: int,
    grid_mass: wp.array(dtype=float),
    grid_momentum: wp.array(dtype=wp.vec3),
):
    """APIC transfer of the element particle's mass, vertex-mean velocity and FEM velocity gradient.

    Gives every node in an element's stress stencil inertia, so the normal-column stress never
    acts on a node that only a far vertex's B-spline tail reaches. The affine part keeps the
    transfer from damping linear velocity fields (a PIC element would add a dt-dependent viscosity).
    """
    e = wp.tid()
    b = e // n_tris
    f = faces[e - b * n_tris]
    i0 = b * n_verts + f[0]
    i1 = b * n_verts + f[1]
    i2 = b * n_verts + f[2]
    c = element_velocity_gradient(x[i0], x[i1], x[i2], v[i0], v[i1], v[i2])
    local = (elem_x[e] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    m = elem_mass[e]
    for i in range(3):
        for j in range(3):
            for k in range(3):
                n = node_index(b, base, i, j, k, dims)
                if n >= 0:
                    w = wts[0, i] * wts[1, j] * wts[2, k]
                    wp.atomic_add(grid_mass, n, w * m)
                    dpos = (wp.vec3(float(i), float(j), float(k)) - fx) * dx
                    wp.atomic_add(grid_momentum, n, (w * m) * (elem_v[e] + c * dpos))
