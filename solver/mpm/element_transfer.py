"""P2G of the garment's particles in one launch: the vertices (mass, APIC momentum, the impulse
of the Lagrangian in-plane force) and the element particles (their normal-column stress and,
optionally, their momentum: Jiang et al. 2017 give them mass; SolverConfig.element_momentum)."""

import warp as wp

from .kernels import APIC_SCALE, atomic_add_vec4, bspline_weights, mark_stencil_blocks, stencil_base, stencil_node, xyz, xyzw
from .launch_chain import chain_wait

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})


# The per-node terms take the stencil offset d in cells, with the particle's constant parts
# (mass times velocity, mass times dx times C) formed once a particle: the scatter loops run
# 27 nodes a particle, and their cost is each thread's chain of instructions.


@wp.func
def vertex_node_momentum(w: float, momentum: wp.vec3, affine_momentum: wp.mat33, d: wp.vec3) -> wp.vec3:
    """A vertex's APIC momentum and in-plane impulse at a stencil node: w (m (v + C dpos) + dt f)
    with dpos = dx d, from momentum = m v + dt f and affine_momentum = m dx C."""
    return w * (momentum + affine_momentum * d)


@wp.func
def element_node_momentum(w: float, momentum: wp.vec3, affine_momentum: wp.mat33, d: wp.vec3, normal_dx: wp.vec3, s: wp.vec3) -> wp.vec3:
    """An element particle's APIC momentum and normal-column stress impulse at a stencil node:
    w m (v + C dpos) + w (n . dpos) s with dpos = dx d, from momentum = m v, affine_momentum =
    m dx C and normal_dx = dx n."""
    return w * (momentum + affine_momentum * d) + (w * wp.dot(normal_dx, d)) * s


@wp.func
def scatter_vertex(p: int, lane: int, lanes: int, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                   affine: wp.array(dtype=wp.mat33), mass: wp.array(dtype=float), force: wp.array(dtype=wp.vec4),
                   origin: wp.array(dtype=wp.vec3), dims: wp.vec3i, block_dims: wp.vec3i, dx: float, dt: float, n_verts: int,
                   grid_mv: wp.array(dtype=wp.vec4), block_flags: wp.array(dtype=int), block_list: wp.array(dtype=int),
                   block_base: wp.array(dtype=wp.vec4i), block_count: wp.array(dtype=int)):
    """This lane's stencil nodes of vertex p: w (m (v + C dpos) + dt f) and w m."""
    b = p // n_verts
    local = (x[p] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    m = mass[p]
    momentum = m * v[p] + dt * xyz(force[p])
    affine_momentum = (m * dx) * affine[p]
    for q in range(lane, 27, lanes):
        n, w, d = stencil_node(b, base, fx, wts, q, dims)
        if n >= 0:
            atomic_add_vec4(grid_mv, n, xyzw(vertex_node_momentum(w, momentum, affine_momentum, d), w * m))
    # after the atomics, which need nothing back: the flag read's latency then overlaps them
    mark_stencil_blocks(block_flags, block_list, block_base, block_count, b, base, dims, block_dims, lane, lanes)


@wp.func
def scatter_element(e: int, lane: int, lanes: int, elem_x: wp.array(dtype=wp.vec3), elem_v: wp.array(dtype=wp.vec3),
                    elem_mass: wp.array(dtype=float), elem_grad: wp.array(dtype=wp.mat33), d3: wp.array(dtype=wp.vec3),
                    normal_stress: wp.array(dtype=wp.vec3), carry_momentum: int, origin: wp.array(dtype=wp.vec3),
                    dims: wp.vec3i, block_dims: wp.vec3i, dx: float, dt: float, n_tris: int,
                    grid_mv: wp.array(dtype=wp.vec4), block_flags: wp.array(dtype=int), block_list: wp.array(dtype=int),
                   block_base: wp.array(dtype=wp.vec4i), block_count: wp.array(dtype=int)):
    """This lane's stencil nodes of element e: -dt dPsi/dd3 (grad w . d3) and, with
    carry_momentum, the APIC transfer of its mass, vertex-mean velocity and FEM velocity gradient
    (element_stress computed it): one float4 atomic a node for all of it.

    The element momentum gives every node in an element's stress stencil inertia, so the
    normal-column stress never acts on a node that only a far vertex's B-spline tail reaches. The
    affine part keeps the transfer from damping linear velocity fields (a PIC element would add a
    dt-dependent viscosity)."""
    b = e // n_tris
    m = float(0.0)
    ve = wp.vec3(0.0)
    c = wp.mat33(0.0)
    if carry_momentum != 0:
        c = elem_grad[e]
        m = elem_mass[e]
        ve = elem_v[e]
    local = (elem_x[e] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    s = normal_stress[e] * (-dt * APIC_SCALE / (dx * dx))
    normal_dx = d3[e] * dx
    momentum = m * ve
    affine_momentum = (m * dx) * c
    for q in range(lane, 27, lanes):
        n, w, d = stencil_node(b, base, fx, wts, q, dims)
        if n >= 0:
            atomic_add_vec4(grid_mv, n, xyzw(element_node_momentum(w, momentum, affine_momentum, d, normal_dx, s), w * m))
    mark_stencil_blocks(block_flags, block_list, block_base, block_count, b, base, dims, block_dims, lane, lanes)


@wp.kernel
def p2g_particles(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    affine: wp.array(dtype=wp.mat33),
    vertex_mass: wp.array(dtype=float),
    vertex_force: wp.array(dtype=wp.vec4),
    elem_x: wp.array(dtype=wp.vec3),
    elem_v: wp.array(dtype=wp.vec3),
    elem_mass: wp.array(dtype=float),
    elem_grad: wp.array(dtype=wp.mat33),
    d3: wp.array(dtype=wp.vec3),
    normal_stress: wp.array(dtype=wp.vec3),
    carry_momentum: int,
    origin: wp.array(dtype=wp.vec3),
    dims: wp.vec3i,
    block_dims: wp.vec3i,
    dx: float,
    dt: float,
    n_verts: int,
    n_tris: int,
    n_vertex_slots: int,
    lanes: int,
    grid_mv: wp.array(dtype=wp.vec4),
    block_flags: wp.array(dtype=int),
    block_list: wp.array(dtype=int),
    block_base: wp.array(dtype=wp.vec4i),
    block_count: wp.array(dtype=int),
):
    """Slots 0 .. n_vertex_slots-1 (= B*V) are the vertices, the rest the elements (B*T); `lanes`
    threads share a slot's 27-node scatter (kernels.py). grid_mv: momentum xyz, mass w; the node
    blocks written are flagged in block_flags (and listed, with SolverConfig.block_list). One launch for both kinds: one kernel boundary
    less per substep, and on the CPU the same order of sums as the vertex pass before the element
    pass."""
    chain_wait()  # before any memory access (launch_chain)
    tid = wp.tid()
    slot = tid // lanes
    lane = tid - slot * lanes
    if slot < n_vertex_slots:
        scatter_vertex(slot, lane, lanes, x, v, affine, vertex_mass, vertex_force, origin, dims, block_dims, dx, dt, n_verts,
                       grid_mv, block_flags, block_list, block_base, block_count)
    else:
        scatter_element(slot - n_vertex_slots, lane, lanes, elem_x, elem_v, elem_mass, elem_grad, d3, normal_stress,
                        carry_momentum, origin, dims, block_dims, dx, dt, n_tris, grid_mv, block_flags, block_list,
                        block_base, block_count)
