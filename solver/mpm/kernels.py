"""Warp kernels of the hybrid Lagrangian/Eulerian cloth MPM step.

Layout: B instances of one garment. Vertex arrays are flat (B*V), element arrays (B*T), grid
arrays (B*N) with N = nx*ny*nz nodes per instance; instance b's grid starts at origin[b].
Material constants (mu, lam, gamma, kappa, friction, isotropic) are per element (B*T), so the
garments of one instance (model.PartMaterials) keep their own materials on the shared grid.
"""

import os

import numpy as np
import warp as wp

from .launch_chain import chain_wait

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})

# Quadratic B-spline: MLS/APIC inertia D_p = dx^2/4 I, so grad w_ip ~= w_ip * 4/dx^2 (x_i - x_p).
APIC_SCALE = 4.0


@wp.func
def bspline_weight(fx: float, i: int) -> float:
    if i == 0:
        return 0.5 * (1.5 - fx) * (1.5 - fx)
    if i == 1:
        return 0.75 - (fx - 1.0) * (fx - 1.0)
    return 0.5 * (fx - 0.5) * (fx - 0.5)


@wp.func
def bspline_weights(fx: wp.vec3) -> wp.mat33:
    """All 9 one-axis weights at once: row = axis, column = stencil node (same values as
    bspline_weight; computed once per particle instead of three times per node)."""
    w = wp.mat33()
    for a in range(3):
        f = fx[a]
        w[a, 0] = 0.5 * (1.5 - f) * (1.5 - f)
        w[a, 1] = 0.75 - (f - 1.0) * (f - 1.0)
        w[a, 2] = 0.5 * (f - 0.5) * (f - 0.5)
    return w


@wp.func
def stencil_base(local: wp.vec3) -> wp.vec3i:
    return wp.vec3i(int(wp.floor(local[0] - 0.5)), int(wp.floor(local[1] - 0.5)), int(wp.floor(local[2] - 0.5)))


@wp.func
def node_index(b: int, base: wp.vec3i, i: int, j: int, k: int, dims: wp.vec3i) -> int:
    """Flat node index, or -1 when the node lies outside instance b's grid. Written without a
    branch (a select), so that the stencil loops built on it unroll into straight-line code."""
    gi = base[0] + i
    gj = base[1] + j
    gk = base[2] + k
    inside = gi >= 0 and gj >= 0 and gk >= 0 and gi < dims[0] and gj < dims[1] and gk < dims[2]
    return wp.where(inside, ((b * dims[0] + gi) * dims[1] + gj) * dims[2] + gk, -1)


@wp.func
def col(m: wp.mat33, j: int) -> wp.vec3:
    return wp.vec3(m[0, j], m[1, j], m[2, j])


# The grid's accumulators are float4 (xyz and a weight, e.g. momentum and mass) so that a
# particle adds to a node in one atomic: on Hopper (sm_90) that is one vector reduction (PTX
# `red.global.add.v4.f32`, no value comes back) where the per-component path issues four, and
# P2G's cost is its atomics (bench/GPU_NOTES.md). Other targets (the CPU, older GPUs) add
# component by component: the same sums.
# The asm names no "memory" clobber, so the compiler may keep loads of other arrays in registers
# across it: no kernel reads an accumulator back in the launch that adds to it (a kernel that
# did would need the clobber, or a fence).
# AVATARBAKE_VECTOR_ATOMICS=0 in the environment (read at import) keeps the per-component path
# on every target: a way to rule the vector instruction out on an unusual toolchain or card.
_VECTOR_ATOMICS = os.environ.get("AVATARBAKE_VECTOR_ATOMICS", "1") != "0"
_ATOMIC_ADD_VEC4 = """
#if defined(__CUDA_ARCH__) && (__CUDA_ARCH__ >= 900) && VECTOR_ATOMICS
    asm volatile("red.global.add.v4.f32 [%0], {%1, %2, %3, %4};"
                 :: "l"(wp::address(buf, i)), "f"(value[0]), "f"(value[1]), "f"(value[2]), "f"(value[3]));
#else
    wp::atomic_add(wp::address(buf, i), value);
#endif
""".replace("VECTOR_ATOMICS", "1" if _VECTOR_ATOMICS else "0")


@wp.func_native(_ATOMIC_ADD_VEC4)
def atomic_add_vec4(buf: wp.array(dtype=wp.vec4), i: int, value: wp.vec4):
    """buf[i] += value, atomically per component (one vector reduction on sm_90)."""
    ...


# Sum over the 32 threads of a warp (tree of shuffles; lane 0 gets the total). Every thread of
# the warp must call it: the gathers launch one 32-thread block a particle. CPU: the value.
_WARP_SUM = """
#if defined(__CUDA_ARCH__)
    float r = value;
    for (int offset = 16; offset > 0; offset >>= 1)
        r += __shfl_down_sync(0xffffffffu, r, offset);
    return r;
#else
    return value;
#endif
"""


@wp.func_native(_WARP_SUM)
def warp_sum(value: float) -> float:
    """Sum of `value` over the calling warp, in lane 0."""
    ...


# Minimum / maximum over the 32 threads of a warp (every thread gets it); all 32 must call it.
# CPU: the value.
_WARP_MIN = """
#if defined(__CUDA_ARCH__)
    float r = value;
    for (int offset = 16; offset > 0; offset >>= 1)
        r = fminf(r, __shfl_xor_sync(0xffffffffu, r, offset));
    return r;
#else
    return value;
#endif
"""
_WARP_MAX = _WARP_MIN.replace("fminf", "fmaxf")


@wp.func_native(_WARP_MIN)
def warp_min(value: float) -> float:
    """Minimum of `value` over the calling warp."""
    ...


@wp.func_native(_WARP_MAX)
def warp_max(value: float) -> float:
    """Maximum of `value` over the calling warp."""
    ...


# 16-byte node values (the grid's float4 arrays) moved in one vector instruction. Warp reads and
# writes a vec3 / vec4 element a float at a time, so a gather's 27 stencil nodes issued 81
# scattered 4-byte loads, each warp instruction touching up to 32 sectors in the load/store
# unit; a float4 load is one instruction (and one sector-set) a node. grid_v is float4 for this
# (xyz velocity, w unused). Arrays from Warp's allocator are 256-byte aligned, so element i of a
# float4 array is 16-byte aligned. CPU: plain element access.
_LOAD_XYZ = """
#if defined(__CUDA_ARCH__)
    const float4 q = __ldg(reinterpret_cast<const float4*>(wp::address(buf, i)));
    return wp::vec3(q.x, q.y, q.z);
#else
    const wp::vec4 q = *wp::address(buf, i);
    return wp::vec3(q[0], q[1], q[2]);
#endif
"""
_LOAD_VEC4 = """
#if defined(__CUDA_ARCH__)
    const float4 q = *reinterpret_cast<const float4*>(wp::address(buf, i));
    return wp::vec4(q.x, q.y, q.z, q.w);
#else
    return *wp::address(buf, i);
#endif
"""
_STORE_VEC4 = """
#if defined(__CUDA_ARCH__)
    *reinterpret_cast<float4*>(wp::address(buf, i)) = make_float4(value[0], value[1], value[2], value[3]);
#else
    *wp::address(buf, i) = value;
#endif
"""


@wp.func_native(_LOAD_XYZ)
def load_xyz(buf: wp.array(dtype=wp.vec4), i: int) -> wp.vec3:
    """xyz of buf[i], one 16-byte load through the read-only cache: only for an array that no
    thread of the launch writes (grid_v in the gathers)."""
    ...


@wp.func_native(_LOAD_VEC4)
def load_vec4(buf: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """buf[i], one 16-byte load."""
    ...


@wp.func_native(_STORE_VEC4)
def store_vec4(buf: wp.array(dtype=wp.vec4), i: int, value: wp.vec4):
    """buf[i] = value, one 16-byte store."""
    ...


@wp.func
def xyzw(xyz: wp.vec3, w: float) -> wp.vec4:
    return wp.vec4(xyz[0], xyz[1], xyz[2], w)


@wp.func
def xyz(a: wp.vec4) -> wp.vec3:
    return wp.vec3(a[0], a[1], a[2])


# --------------------------------------------------------------------------- constitutive model


@wp.func
def gram_schmidt_q(f: wp.mat33) -> wp.mat33:
    """Q of F = QR with r11, r22 > 0 and det Q = +1 (q3 = q1 x q2, so r33 < 0 means inverted)."""
    f1 = col(f, 0)
    f2 = col(f, 1)
    q1 = wp.vec3(1.0, 0.0, 0.0)
    if wp.length(f1) > 1.0e-12:
        q1 = wp.normalize(f1)
    u2 = f2 - wp.dot(q1, f2) * q1
    if wp.length(u2) < 1.0e-12:
        # Collapsed triangle: any direction orthogonal to q1 keeps Q a rotation.
        a = wp.vec3(0.0, 1.0, 0.0)
        if wp.abs(q1[1]) > 0.9:
            a = wp.vec3(0.0, 0.0, 1.0)
        u2 = a - wp.dot(q1, a) * q1
    q2 = wp.normalize(u2)
    q3 = wp.cross(q1, q2)
    return wp.matrix_from_cols(q1, q2, q3)


@wp.func
def clamp_diag(r: wp.mat33) -> wp.mat33:
    """R with its diagonal kept away from 0 so R^-T stays finite on collapsed elements."""
    out = r
    for i in range(3):
        d = r[i, i]
        if wp.abs(d) < 1.0e-2:
            if d < 0.0:
                out[i, i] = -1.0e-2
            else:
                out[i, i] = 1.0e-2
    return out


@wp.func
def polar_rotation_2d(a: float, b: float, c: float, d: float) -> wp.vec2:
    """(cos, sin) of the rotation of the 2x2 polar decomposition of [[a, b], [c, d]]."""
    x = a + d
    y = c - b
    n = wp.sqrt(x * x + y * y)
    if n < 1.0e-12:
        return wp.vec2(1.0, 0.0)
    return wp.vec2(x / n, y / n)


@wp.func
def qr_energy_gradient(r: wp.mat33, mu: float, lam: float, gamma: float, kappa: float) -> wp.mat33:
    """dpsi/dR (upper triangular) of in-plane fixed-corotated + shear + compression-only normal."""
    r11 = r[0, 0]
    r12 = r[0, 1]
    r22 = r[1, 1]
    cs = polar_rotation_2d(r11, r12, 0.0, r22)
    # U = [[c, -s], [s, c]]; fixed-corotated: 2 mu (R^ - U) + lam (J - 1) cof(R^)
    j = r11 * r22
    g = wp.mat33(0.0)
    g[0, 0] = 2.0 * mu * (r11 - cs[0]) + lam * (j - 1.0) * r22
    g[0, 1] = 2.0 * mu * (r12 + cs[1])
    g[1, 1] = 2.0 * mu * (r22 - cs[0]) + lam * (j - 1.0) * r11
    g[0, 2] = gamma * r[0, 2]
    g[1, 2] = gamma * r[1, 2]
    r33 = r[2, 2]
    if r33 < 1.0:
        g[2, 2] = -kappa * (1.0 - r33) * (1.0 - r33)
    return g


@wp.func
def qr_energy(r: wp.mat33, mu: float, lam: float, gamma: float, kappa: float) -> float:
    r11 = r[0, 0]
    r12 = r[0, 1]
    r22 = r[1, 1]
    cs = polar_rotation_2d(r11, r12, 0.0, r22)
    j = r11 * r22
    e = (r11 - cs[0]) * (r11 - cs[0]) + (r12 + cs[1]) * (r12 + cs[1])
    e += cs[1] * cs[1] + (r22 - cs[0]) * (r22 - cs[0])
    psi = mu * e + 0.5 * lam * (j - 1.0) * (j - 1.0)
    psi += 0.5 * gamma * (r[0, 2] * r[0, 2] + r[1, 2] * r[1, 2])
    r33 = r[2, 2]
    if r33 < 1.0:
        psi += kappa / 3.0 * (1.0 - r33) * (1.0 - r33) * (1.0 - r33)
    return psi


@wp.func
def anisotropic_pk1(f: wp.mat33, mu: float, lam: float, gamma: float, kappa: float) -> wp.mat33:
    """P = Q A R^-T, A = (dpsi/dR) R^T made symmetric from its upper triangle (QR-energy rule)."""
    q = gram_schmidt_q(f)
    r = wp.transpose(q) * f
    g = qr_energy_gradient(r, mu, lam, gamma, kappa)
    a = g * wp.transpose(r)
    for i in range(3):
        for k in range(i):
            a[i, k] = a[k, i]
    return q * a * wp.transpose(wp.inverse(clamp_diag(r)))


@wp.func
def fixed_corotated_pk1(f: wp.mat33, mu: float, lam: float) -> wp.mat33:
    """Isotropic ablation: P = 2 mu (F - R) + lam (J - 1) J F^-T, on the full 3x3 F."""
    u = wp.mat33()
    s = wp.vec3()
    v = wp.mat33()
    wp.svd3(f, u, s, v)
    # Make U, V proper rotations; an inverted F then shows as a negative smallest singular value.
    if wp.determinant(u) < 0.0:
        u = wp.matrix_from_cols(col(u, 0), col(u, 1), -col(u, 2))
        s = wp.vec3(s[0], s[1], -s[2])
    if wp.determinant(v) < 0.0:
        v = wp.matrix_from_cols(col(v, 0), col(v, 1), -col(v, 2))
        s = wp.vec3(s[0], s[1], -s[2])
    rot = u * wp.transpose(v)
    j = s[0] * s[1] * s[2]
    # J F^-T written as the cofactor so that a collapsed F stays finite.
    cof = u * wp.diag(wp.vec3(s[1] * s[2], s[0] * s[2], s[0] * s[1])) * wp.transpose(v)
    return 2.0 * mu * (f - rot) + lam * (j - 1.0) * cof


@wp.func
def element_frame(x0: wp.vec3, x1: wp.vec3, x2: wp.vec3, d3: wp.vec3) -> wp.mat33:
    return wp.matrix_from_cols(x1 - x0, x2 - x0, d3)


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


@wp.func
def element_forces(
    e: int,
    i0: int,
    i1: int,
    i2: int,
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    d: wp.vec3,
    rest_inv: wp.array(dtype=wp.mat33),
    volume: wp.array(dtype=float),
    mu: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    gamma: wp.array(dtype=float),
    kappa: wp.array(dtype=float),
    isotropic: wp.array(dtype=int),
    carry_momentum: int,
    vertex_force: wp.array(dtype=wp.vec4),
    normal_stress: wp.array(dtype=wp.vec3),
    elem_grad: wp.array(dtype=wp.mat33),
):
    """Element e (vertices i0, i1, i2 at x, normal column d): in-plane stress -> Lagrangian vertex
    forces (added to vertex_force); normal column -> element stress for the grid; with
    carry_momentum, the element's FEM velocity gradient for its APIC transfer (computed here once,
    not by each thread that shares the element's scatter)."""
    fh = element_frame(x[i0], x[i1], x[i2], d) * rest_inv[e]
    p = wp.mat33(0.0)
    if isotropic[e] != 0:
        p = fixed_corotated_pk1(fh, mu[e], lam[e])
    else:
        p = anisotropic_pk1(fh, mu[e], lam[e], gamma[e], kappa[e])
    # dPsi/dD for D = [d1 d2 d3], Psi = V psi(D R0^-1)
    g = volume[e] * p * wp.transpose(rest_inv[e])
    f1 = -col(g, 0)
    f2 = -col(g, 1)
    atomic_add_vec4(vertex_force, i1, xyzw(f1, 0.0))
    atomic_add_vec4(vertex_force, i2, xyzw(f2, 0.0))
    atomic_add_vec4(vertex_force, i0, xyzw(-(f1 + f2), 0.0))
    normal_stress[e] = col(g, 2)
    if carry_momentum != 0:
        elem_grad[e] = element_velocity_gradient(x[i0], x[i1], x[i2], v[i0], v[i1], v[i2])


@wp.kernel
def element_stress(
    x: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    d3: wp.array(dtype=wp.vec3),
    rest_inv: wp.array(dtype=wp.mat33),
    volume: wp.array(dtype=float),
    mu: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    gamma: wp.array(dtype=float),
    kappa: wp.array(dtype=float),
    isotropic: wp.array(dtype=int),
    n_verts: int,
    n_tris: int,
    v: wp.array(dtype=wp.vec3),
    carry_momentum: int,
    vertex_force: wp.array(dtype=wp.vec4),
    normal_stress: wp.array(dtype=wp.vec3),
    elem_grad: wp.array(dtype=wp.mat33),
):
    """element_forces of every element at the state (x, v, d3). Launched only when the previous
    substep's element update did not already compute them (MPMSolver.transfer_p2g)."""
    chain_wait()  # before any memory access (launch_chain)
    e = wp.tid()
    b = e // n_tris
    f = faces[e - b * n_tris]
    element_forces(e, b * n_verts + f[0], b * n_verts + f[1], b * n_verts + f[2], x, v, d3[e], rest_inv, volume, mu, lam, gamma,
                   kappa, isotropic, carry_momentum, vertex_force, normal_stress, elem_grad)


@wp.kernel
def eval_pk1(
    f: wp.array(dtype=wp.mat33),
    params: wp.vec4,
    isotropic: int,
    p_out: wp.array(dtype=wp.mat33),
    psi_out: wp.array(dtype=float),
):
    """Test hook: stress and energy density of given F (params = mu, lam, gamma, kappa)."""
    i = wp.tid()
    q = gram_schmidt_q(f[i])
    r = wp.transpose(q) * f[i]
    if isotropic != 0:
        p_out[i] = fixed_corotated_pk1(f[i], params[0], params[1])
    else:
        p_out[i] = anisotropic_pk1(f[i], params[0], params[1], params[2], params[3])
    psi_out[i] = qr_energy(r, params[0], params[1], params[2], params[3])


# --------------------------------------------------------------------------- transfers


@wp.func
def stencil_offset(q: int) -> wp.vec3i:
    """Node q (0..26) of the 3x3x3 stencil, in the order of three nested i, j, k loops."""
    return wp.vec3i(q // 9, (q // 3) % 3, q % 3)


@wp.func
def axis_weight(w0: float, w1: float, w2: float, i: int) -> float:
    """w_i of one axis, picked by selects: indexing a matrix with a run-time i put the weights
    in local memory (sm_90 PTX: three ld.local a node in the scatter and gather loops)."""
    return wp.where(i == 0, w0, wp.where(i == 1, w1, w2))


@wp.func
def stencil_node(b: int, base: wp.vec3i, fx: wp.vec3, wts: wp.mat33, q: int, dims: wp.vec3i):
    """Stencil node q of a particle: (flat node index or -1 outside the grid, B-spline weight,
    node position minus particle position in cells: times dx for metres)."""
    o = stencil_offset(q)
    n = node_index(b, base, o[0], o[1], o[2], dims)
    w = (axis_weight(wts[0, 0], wts[0, 1], wts[0, 2], o[0]) * axis_weight(wts[1, 0], wts[1, 1], wts[1, 2], o[1])
         * axis_weight(wts[2, 0], wts[2, 1], wts[2, 2], o[2]))
    return n, w, wp.vec3(float(o[0]), float(o[1]), float(o[2])) - fx


# Node blocks: the grid is tiled in BLOCK^3-node blocks, and P2G flags the blocks its stencils
# touch, so the node pass visits only flagged blocks (a garment fills a small part of its box).
BLOCK = 4


@wp.func
def mark_stencil_blocks(flags: wp.array(dtype=int), block_list: wp.array(dtype=int), block_base: wp.array(dtype=wp.vec4i),
                        block_count: wp.array(dtype=int), b: int, base: wp.vec3i, dims: wp.vec3i, block_dims: wp.vec3i, lane: int,
                        lanes: int):
    """Flag the (up to 8) node blocks holding the 3x3x3 stencil at `base` of instance b; this
    lane does corners lane, lane + lanes, ... An empty `flags` (the node pass runs over every
    node: SolverConfig.node_blocks off) marks nothing.

    Without a list: plain stores of 1 (racing writers agree). With one (SolverConfig.block_list),
    the thread whose compare-and-swap turns a flag from 0 to 1 also appends the block to
    block_list (block_count counts them), so the node pass can visit the flagged blocks alone,
    and the block's instance and first node in block_base (the node pass would otherwise decode
    them from the block index with six integer divisions by run-time sizes in every thread); a
    plain read first keeps most markings of an already flagged block off the atomics."""
    if flags.shape[0] == 0:
        return
    for c in range(lane, 8, lanes):
        gi = base[0] + 2 * (c // 4)
        gj = base[1] + 2 * ((c // 2) % 2)
        gk = base[2] + 2 * (c % 2)
        gi = wp.clamp(gi, 0, dims[0] - 1)
        gj = wp.clamp(gj, 0, dims[1] - 1)
        gk = wp.clamp(gk, 0, dims[2] - 1)
        blk = ((b * block_dims[0] + gi // BLOCK) * block_dims[1] + gj // BLOCK) * block_dims[2] + gk // BLOCK
        if block_list.shape[0] == 0:
            flags[blk] = 1
        elif flags[blk] == 0:
            if wp.atomic_cas(flags, blk, 0, 1) == 0:
                slot = wp.atomic_add(block_count, 0, 1)
                block_list[slot] = blk
                block_base[slot] = wp.vec4i(b, (gi // BLOCK) * BLOCK, (gj // BLOCK) * BLOCK, (gk // BLOCK) * BLOCK)


# Scatter kernels (P2G, splats) take `lanes`: that many threads share one particle's 27 stencil
# nodes (thread `lane` does nodes lane, lane + lanes, ...). On a GPU a cloth's 10-20k particles
# fill a few percent of the card, and 27 serial atomics per thread leave it waiting on latency;
# lanes > 1 spreads them over more threads. lanes = 1 is the plain loop (the CPU's choice).


@wp.func
def attached_position(body_faces: wp.array(dtype=wp.vec3i), body_x: wp.array(dtype=wp.vec3), tri: int, bc: wp.vec3,
                      offset: float) -> wp.vec3:
    """Where an attached vertex sits: on its body triangle, `offset` metres along the triangle's
    unit normal (a waistband sits on the skin, not in it)."""
    f = body_faces[tri]
    x0 = body_x[f[0]]
    x1 = body_x[f[1]]
    x2 = body_x[f[2]]
    nrm = wp.cross(x1 - x0, x2 - x0)
    length = wp.length(nrm)
    unit = wp.where(length > 1.0e-20, nrm / length, wp.vec3(0.0))
    return bc[0] * x0 + bc[1] * x1 + bc[2] * x2 + offset * unit


@wp.func
def face_interpolate(body_faces: wp.array(dtype=wp.vec3i), per_vertex: wp.array(dtype=wp.vec3), tri: int, bc: wp.vec3) -> wp.vec3:
    """A per-vertex body quantity (position, velocity) at barycentric coordinates bc of face tri."""
    f = body_faces[tri]
    return bc[0] * per_vertex[f[0]] + bc[1] * per_vertex[f[1]] + bc[2] * per_vertex[f[2]]


@wp.func
def surface_velocity(body_faces: wp.array(dtype=wp.vec3i), body_v: wp.array(dtype=wp.vec3), tri: int, bc: wp.vec3) -> wp.vec3:
    """Velocity of the point at barycentric coordinates bc of body face tri."""
    return face_interpolate(body_faces, body_v, tri, bc)


@wp.func
def gather_velocity(grid_v: wp.array(dtype=wp.vec4), b: int, base: wp.vec3i, fx: wp.vec3, wts: wp.mat33, q: int, dims: wp.vec3i,
                    v: wp.vec3, c: wp.mat33, outside: int):
    """Stencil node q's share of a particle's APIC gather: (v + w v_i, S + w v_i d_i^T with d_i the
    node's offset from the particle in cells, outside = 1 if the node lies off the grid).
    apic_gather turns S into C = 4/dx^2 sum w v_i (x_i - x_p)^T = (4/dx) S once, not a node: the
    gathers wait on each thread's chain of instructions (bench/GPU_NOTES.md), and the per-node
    scale cost 18 multiplies a node where w v_i d_i^T costs 3 and 9 fused multiply-adds.

    No branch: a node off the grid reads node 0 and adds zero, so that the 27 reads of an
    unrolled gather can be issued together instead of one memory latency after another."""
    n, w, d = stencil_node(b, base, fx, wts, q, dims)
    inside = n >= 0
    gv = load_xyz(grid_v, wp.max(n, 0))
    wg = wp.where(inside, w, 0.0) * gv  # weight 0, not a skipped read: a select of the read becomes a branch again
    return v + wg, c + wp.outer(wg, d), wp.where(inside, outside, 1)


@wp.func
def load_column(grid_v: wp.array(dtype=wp.vec4), b: int, base: wp.vec3i, i: int, j: int, dims: wp.vec3i) -> wp.mat33:
    """The velocities of stencil nodes (i, j, 0..2) as rows (node 0's where a node lies off the
    grid; add_column weighs those by zero)."""
    return wp.matrix_from_rows(load_xyz(grid_v, wp.max(node_index(b, base, i, j, 0, dims), 0)),
                               load_xyz(grid_v, wp.max(node_index(b, base, i, j, 1, dims), 0)),
                               load_xyz(grid_v, wp.max(node_index(b, base, i, j, 2, dims), 0)))


@wp.func
def add_column(col_v: wp.mat33, i: int, j: int, b: int, base: wp.vec3i, fx: wp.vec3, wts: wp.mat33, dims: wp.vec3i,
               v: wp.vec3, c: wp.mat33, outside: int):
    """gather_velocity of stencil nodes (i, j, 0..2) from their loaded velocities."""
    for k in range(3):
        q = i * 9 + j * 3 + k
        n, w, d = stencil_node(b, base, fx, wts, q, dims)
        inside = n >= 0
        wg = wp.where(inside, w, 0.0) * wp.vec3(col_v[k, 0], col_v[k, 1], col_v[k, 2])
        v = v + wg
        c = c + wp.outer(wg, d)
        outside = wp.where(inside, outside, 1)
    return v, c, outside


@wp.func
def apic_gather(grid_v: wp.array(dtype=wp.vec4), b: int, local: wp.vec3, lane: int, lanes: int, prefetch: int, dims: wp.vec3i,
                dx: float):
    """(v, C, outside) of the particle at grid coordinate `local` on instance b's grid: the APIC
    gather over its 27 stencil nodes. lanes = 1: one thread, constant loops (Warp unrolls them);
    with `prefetch` the 27 loads are written first and the sums after them (SolverConfig.
    gather_prefetch). lanes = 32 (a 32-thread block a particle, CUDA): thread `lane` reads node
    `lane`, warp shuffles add them up; the sums are valid in lane 0 only."""
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    v = wp.vec3(0.0)
    c = wp.mat33(0.0)
    outside = int(0)
    if lanes == 1 and prefetch != 0:
        # all 27 loads in flight at once: a gather waits on memory (ncu, H100: two thirds of G2P's
        # stalls are on its loads, at ~2 warps a multiprocessor), and the compiler left the
        # accumulating loop with a few loads in flight at a time
        m00 = load_column(grid_v, b, base, 0, 0, dims)
        m01 = load_column(grid_v, b, base, 0, 1, dims)
        m02 = load_column(grid_v, b, base, 0, 2, dims)
        m10 = load_column(grid_v, b, base, 1, 0, dims)
        m11 = load_column(grid_v, b, base, 1, 1, dims)
        m12 = load_column(grid_v, b, base, 1, 2, dims)
        m20 = load_column(grid_v, b, base, 2, 0, dims)
        m21 = load_column(grid_v, b, base, 2, 1, dims)
        m22 = load_column(grid_v, b, base, 2, 2, dims)
        v, c, outside = add_column(m00, 0, 0, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m01, 0, 1, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m02, 0, 2, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m10, 1, 0, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m11, 1, 1, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m12, 1, 2, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m20, 2, 0, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m21, 2, 1, b, base, fx, wts, dims, v, c, outside)
        v, c, outside = add_column(m22, 2, 2, b, base, fx, wts, dims, v, c, outside)
    elif lanes == 1:
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    v, c, outside = gather_velocity(grid_v, b, base, fx, wts, i * 9 + j * 3 + k, dims, v, c, outside)
    else:
        if lane < 27:
            v, c, outside = gather_velocity(grid_v, b, base, fx, wts, lane, dims, v, c, outside)
        v = wp.vec3(warp_sum(v[0]), warp_sum(v[1]), warp_sum(v[2]))
        for r in range(3):
            c[r, 0] = warp_sum(c[r, 0])
            c[r, 1] = warp_sum(c[r, 1])
            c[r, 2] = warp_sum(c[r, 2])
        outside = int(warp_sum(float(outside)))
    return v, c * (APIC_SCALE / dx), outside


@wp.kernel
def g2p_vertices(
    x: wp.array(dtype=wp.vec3),
    v_old: wp.array(dtype=wp.vec3),
    grid_v: wp.array(dtype=wp.vec4),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    dt: float,
    v_max: float,
    n_verts: int,
    follow_body: int,
    vertex_att: wp.array(dtype=int),
    att_tri: wp.array(dtype=int),
    att_bary: wp.array(dtype=wp.vec3),
    att_offset: wp.array(dtype=float),
    body_faces: wp.array(dtype=wp.vec3i),
    body_x: wp.array(dtype=wp.vec3),
    body_v: wp.array(dtype=wp.vec3),
    lanes: int,
    prefetch: int,
    clear_force: int,
    x_out: wp.array(dtype=wp.vec3),
    v_out: wp.array(dtype=wp.vec3),
    affine_out: wp.array(dtype=wp.mat33),
    fault: wp.array(dtype=int),
    vertex_force: wp.array(dtype=wp.vec4),
):
    """APIC G2P; a non-finite or over-CFL result is never written (fault bit set instead).
    With follow_body, attached vertices (vertex_att >= 0) then ride their body triangle: grid C,
    body position and velocity. body_x is the body at the end of the substep (update_nodes
    advanced it). With clear_force, vertex_force is zeroed for update_elements to fill.

    Launch dim (particles, lanes): lanes = 1 is a thread a vertex; lanes = 32 (CUDA, launched
    with 32-thread blocks) shares the 27 stencil reads over a warp (apic_gather), and lane 0
    writes the vertex."""
    chain_wait()  # before any memory access (launch_chain)
    p, lane = wp.tid()
    b = p // n_verts
    xp = x[p]
    a = int(-1)
    if follow_body != 0:
        a = vertex_att[p - b * n_verts]  # read before the gather: its latency then overlaps the gather's
    v, c, outside = apic_gather(grid_v, b, (xp - origin[b]) / dx, lane, lanes, prefetch, dims, dx)
    if lane != 0:
        return
    if outside != 0:
        wp.atomic_or(fault, b, 4)
    speed = wp.length(v)
    x_new = xp
    if not wp.isfinite(speed) or not wp.isfinite(c[0, 0] + c[1, 1] + c[2, 2] + c[0, 1] + c[1, 2] + c[2, 0] + c[1, 0] + c[2, 1] + c[0, 2]):
        wp.atomic_or(fault, b, 1)
        v = wp.vec3(0.0)
        c = wp.mat33(0.0)
    else:
        if speed > v_max:
            # Keep the particle inside its B-spline support; counts as a CFL violation.
            wp.atomic_or(fault, b, 2)
            v = v * (v_max / speed)
            c = wp.mat33(0.0)
        x_new = xp + dt * v
    if a >= 0:
        x_new = attached_position(body_faces, body_x, att_tri[a], att_bary[a], att_offset[a])
        v = surface_velocity(body_faces, body_v, att_tri[a], att_bary[a])
    x_out[p] = x_new
    v_out[p] = v
    affine_out[p] = c
    if clear_force != 0:
        vertex_force[p] = wp.vec4(0.0)  # this substep's P2G used it; update_elements adds the next


@wp.kernel
def update_elements(
    x_new: wp.array(dtype=wp.vec3),
    v_new: wp.array(dtype=wp.vec3),
    faces: wp.array(dtype=wp.vec3i),
    elem_x: wp.array(dtype=wp.vec3),
    d3: wp.array(dtype=wp.vec3),
    rest_inv: wp.array(dtype=wp.mat33),
    gamma: wp.array(dtype=float),
    kappa: wp.array(dtype=float),
    friction: wp.array(dtype=float),
    isotropic: wp.array(dtype=int),
    grid_v: wp.array(dtype=wp.vec4),
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    dx: float,
    dt: float,
    n_verts: int,
    n_tris: int,
    lanes: int,
    prefetch: int,
    volume: wp.array(dtype=float),
    mu: wp.array(dtype=float),
    lam: wp.array(dtype=float),
    carry_momentum: int,
    stress_next: int,
    elem_x_out: wp.array(dtype=wp.vec3),
    elem_v_out: wp.array(dtype=wp.vec3),
    d3_out: wp.array(dtype=wp.vec3),
    vertex_force: wp.array(dtype=wp.vec4),
    normal_stress: wp.array(dtype=wp.vec3),
    elem_grad: wp.array(dtype=wp.mat33),
):
    """Element particle: x, v = mean of its vertices; d3 <- (I + dt grad v) d3; return mapping.
    With stress_next, then element_forces of the new state (g2p_vertices zeroed vertex_force).
    Launched like g2p_vertices (lanes threads an element, lane 0 writes)."""
    chain_wait()  # before any memory access (launch_chain)
    e, lane = wp.tid()
    b = e // n_tris
    # the element's own data first (two dependent reads: its face, then its vertices): their
    # latency then overlaps the gather's instead of following it
    f = faces[e - b * n_tris]
    i0 = b * n_verts + f[0]
    i1 = b * n_verts + f[1]
    i2 = b * n_verts + f[2]
    x0 = x_new[i0]
    x1 = x_new[i1]
    x2 = x_new[i2]
    d_old = d3[e]
    _v, grad_v, _outside = apic_gather(grid_v, b, (elem_x[e] - origin[b]) / dx, lane, lanes, prefetch, dims, dx)
    if lane != 0:
        return
    d = d_old + dt * (grad_v * d_old)
    elem_x_out[e] = (x0 + x1 + x2) / 3.0
    elem_v_out[e] = (v_new[i0] + v_new[i1] + v_new[i2]) / 3.0
    if isotropic[e] == 0:
        fh = element_frame(x0, x1, x2, d) * rest_inv[e]
        q = gram_schmidt_q(fh)
        r = wp.transpose(q) * fh
        r13 = r[0, 2]
        r23 = r[1, 2]
        r33 = r[2, 2]
        if r33 > 1.0:
            # Separation: the layer is free to open, no tension along the normal, no shear.
            r33 = 1.0
            r13 = 0.0
            r23 = 0.0
        else:
            # Friction cone: shear traction gamma |r_s| bounded by c_f times the normal traction.
            shear = gamma[e] * wp.sqrt(r13 * r13 + r23 * r23)
            bound = friction[e] * kappa[e] * (1.0 - r33) * (1.0 - r33)
            if shear > bound:
                s = bound / shear
                r13 = r13 * s
                r23 = r23 * s
        d = q * wp.vec3(r13, r23, r33)
    if not wp.isfinite(d[0] + d[1] + d[2]):
        d = d_old
    d3_out[e] = d
    if stress_next != 0:
        # the next substep's element stress, from this element's new state (one launch less)
        element_forces(e, i0, i1, i2, x_new, v_new, d, rest_inv, volume, mu, lam, gamma, kappa, isotropic, carry_momentum,
                       vertex_force, normal_stress, elem_grad)


# --------------------------------------------------------------------------- grid placement


@wp.kernel
def particle_bounds(
    x: wp.array(dtype=wp.vec3),
    n_verts: int,
    threads_per_instance: int,
    warp_reduce: int,
    lo: wp.array2d(dtype=float),
    hi: wp.array2d(dtype=float),
):
    """Garment box per instance. Thread t of instance b takes vertices t, t + T, ... (T =
    threads_per_instance) and adds one min and one max per axis: a thread a vertex would put
    every vertex's atomics on the same six addresses (38 us a launch on an H200 for 10k). With
    warp_reduce (CUDA, T a multiple of 32) a warp first reduces its threads' boxes by shuffles
    and its first thread alone adds them: 32 times fewer atomics on those six addresses."""
    chain_wait()  # before any memory access (launch_chain)
    tid = wp.tid()
    b = tid // threads_per_instance
    t = tid - b * threads_per_instance
    q_lo = wp.vec3(1.0e30)
    q_hi = wp.vec3(-1.0e30)
    for i in range(t, n_verts, threads_per_instance):
        q = x[b * n_verts + i]
        q_lo = wp.min(q_lo, q)
        q_hi = wp.max(q_hi, q)
    if warp_reduce != 0:
        q_lo = wp.vec3(warp_min(q_lo[0]), warp_min(q_lo[1]), warp_min(q_lo[2]))
        q_hi = wp.vec3(warp_max(q_hi[0]), warp_max(q_hi[1]), warp_max(q_hi[2]))
        if t % 32 != 0:
            return
    if t < n_verts:
        for c in range(3):
            wp.atomic_min(lo, b, c, q_lo[c])
            wp.atomic_max(hi, b, c, q_hi[c])


@wp.kernel
def centre_grid(
    lo: wp.array2d(dtype=float),
    hi: wp.array2d(dtype=float),
    dims: wp.vec3i,
    dx: float,
    origin: wp.array(dtype=wp.vec3),
):
    """Grid origin on the dx lattice so that the garment's box sits in the middle of the grid."""
    chain_wait()  # before any memory access (launch_chain)
    b = wp.tid()
    o = wp.vec3(0.0)
    for c in range(3):
        centre = 0.5 * (lo[b, c] + hi[b, c])
        o[c] = (wp.floor(centre / dx) - float(dims[c] / 2)) * dx
    origin[b] = o


def morton_codes(points: np.ndarray, cell: float) -> np.ndarray:
    """Morton (Z-order) code of each point's cell of edge `cell` (20 bits an axis): sorting by it
    keeps a run of points in a compact region."""
    cells = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    cells = np.clip(cells, 0, (1 << 20) - 1)
    code = np.zeros(len(points), dtype=np.int64)
    for bit in range(20):
        for axis in range(3):
            code |= ((cells[:, axis] >> bit) & 1) << (3 * bit + axis)
    return code
