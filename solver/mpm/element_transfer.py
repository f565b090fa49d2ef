"""P2G of the garment's particles in one launch: the vertices (mass, APIC momentum, the impulse
of the Lagrangian in-plane force) and the element particles (their normal-column stress and,
optionally, their momentum: Jiang et al. 2017 give them mass; SolverConfig.element_momentum)."""

import numpy as np
import warp as wp

from .kernels import (APIC_SCALE, TILE_BLOCK, TILE_REACH, atomic_add_vec4, bspline_weights, mark_stencil_blocks, morton_codes,
                      stencil_base, stencil_node, stencil_offset, tile_begin, tile_entry, tile_flush, tile_or_grid_add, xyz,
                      xyzw)

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})


@wp.func
def vertex_node_momentum(w: float, m: float, vp: wp.vec3, cp: wp.mat33, dpos: wp.vec3, impulse: wp.vec3) -> wp.vec3:
    """A vertex's APIC momentum and in-plane impulse at a stencil node (weight w, offset dpos)."""
    return w * (m * (vp + cp * dpos) + impulse)


@wp.func
def element_node_momentum(w: float, m: float, ve: wp.vec3, c: wp.mat33, dpos: wp.vec3, normal: wp.vec3, s: wp.vec3) -> wp.vec3:
    """An element particle's APIC momentum and normal-column stress impulse at a stencil node."""
    return (w * m) * (ve + c * dpos) + (w * wp.dot(normal, dpos)) * s


@wp.func
def scatter_vertex(p: int, lane: int, lanes: int, x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                   affine: wp.array(dtype=wp.mat33), mass: wp.array(dtype=float), force: wp.array(dtype=wp.vec4),
                   origin: wp.array(dtype=wp.vec3), dims: wp.vec3i, block_dims: wp.vec3i, dx: float, dt: float, n_verts: int,
                   grid_mv: wp.array(dtype=wp.vec4), block_flags: wp.array(dtype=int), block_list: wp.array(dtype=int),
                   block_count: wp.array(dtype=int)):
    """This lane's stencil nodes of vertex p: w (m (v + C dpos) + dt f) and w m."""
    b = p // n_verts
    local = (x[p] - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    m = mass[p]
    impulse = dt * xyz(force[p])
    vp = v[p]
    cp = affine[p]
    mark_stencil_blocks(block_flags, block_list, block_count, b, base, dims, block_dims, lane, lanes)
    for q in range(lane, 27, lanes):
        n, w, dpos = stencil_node(b, base, fx, wts, q, dims, dx)
        if n >= 0:
            atomic_add_vec4(grid_mv, n, xyzw(vertex_node_momentum(w, m, vp, cp, dpos, impulse), w * m))


@wp.func
def scatter_element(e: int, lane: int, lanes: int, elem_x: wp.array(dtype=wp.vec3), elem_v: wp.array(dtype=wp.vec3),
                    elem_mass: wp.array(dtype=float), elem_grad: wp.array(dtype=wp.mat33), d3: wp.array(dtype=wp.vec3),
                    normal_stress: wp.array(dtype=wp.vec3), carry_momentum: int, origin: wp.array(dtype=wp.vec3),
                    dims: wp.vec3i, block_dims: wp.vec3i, dx: float, dt: float, n_tris: int,
                    grid_mv: wp.array(dtype=wp.vec4), block_flags: wp.array(dtype=int), block_list: wp.array(dtype=int),
                   block_count: wp.array(dtype=int)):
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
    normal = d3[e]
    mark_stencil_blocks(block_flags, block_list, block_count, b, base, dims, block_dims, lane, lanes)
    for q in range(lane, 27, lanes):
        n, w, dpos = stencil_node(b, base, fx, wts, q, dims, dx)
        if n >= 0:
            atomic_add_vec4(grid_mv, n, xyzw(element_node_momentum(w, m, ve, c, dpos, normal, s), w * m))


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
    block_count: wp.array(dtype=int),
):
    """Slots 0 .. n_vertex_slots-1 (= B*V) are the vertices, the rest the elements (B*T); `lanes`
    threads share a slot's 27-node scatter (kernels.py). grid_mv: momentum xyz, mass w; the node
    blocks written are flagged in block_flags (and listed, with SolverConfig.block_list). One launch for both kinds: one kernel boundary
    less per substep, and on the CPU the same order of sums as the vertex pass before the element
    pass."""
    tid = wp.tid()
    slot = tid // lanes
    lane = tid - slot * lanes
    if slot < n_vertex_slots:
        scatter_vertex(slot, lane, lanes, x, v, affine, vertex_mass, vertex_force, origin, dims, block_dims, dx, dt, n_verts,
                       grid_mv, block_flags, block_list, block_count)
    else:
        scatter_element(slot - n_vertex_slots, lane, lanes, elem_x, elem_v, elem_mass, elem_grad, d3, normal_stress,
                        carry_momentum, origin, dims, block_dims, dx, dt, n_tris, grid_mv, block_flags, block_list,
                        block_count)


# --------------------------------------------------------------------------- tiled P2G
# SolverConfig.p2g_tile (Wang et al. 2020's shared-memory blocks, without the sort): a CUDA block
# of TILE_BLOCK particles, taken in a fixed space-filling (Morton) order of the rest pose,
# adds into a TILE^3-node float4 tile in shared memory around the block's middle particle, then
# writes each touched tile node to the grid with one atomic. Nodes outside the tile go to the
# grid directly. On the bench dress, Morton blocks of 64 with a 10^3 tile need 3.4x fewer grid
# atomics than one a node a particle (numpy, bench/GPU_NOTES.md). The CPU has no tile: it adds
# to the grid as p2g_particles does (with the identity order, the same sums in the same order).


@wp.func
def slot_position(slot: int, n_vertex_slots: int, x: wp.array(dtype=wp.vec3), elem_x: wp.array(dtype=wp.vec3)) -> wp.vec3:
    if slot < n_vertex_slots:
        return x[slot]
    return elem_x[slot - n_vertex_slots]


@wp.func
def slot_instance(slot: int, n_vertex_slots: int, n_verts: int, n_tris: int) -> int:
    if slot < n_vertex_slots:
        return slot // n_verts
    return (slot - n_vertex_slots) // n_tris


@wp.kernel
def p2g_particles_tiled(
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
    order: wp.array(dtype=int),
    scratch: wp.array(dtype=wp.vec4),
    grid_mv: wp.array(dtype=wp.vec4),
    block_flags: wp.array(dtype=int),
    block_list: wp.array(dtype=int),
    block_count: wp.array(dtype=int),
):
    """p2g_particles' sums, a thread a slot, slot order[tid] (tid past the end: no particle).
    Launched over the slots padded to whole TILE_BLOCK blocks, with that block size: every
    thread of a block reaches the tile's barriers."""
    tid = wp.tid()
    n_slots = order.shape[0]
    active = tid < n_slots
    slot = order[wp.min(tid, n_slots - 1)]
    is_vertex = slot < n_vertex_slots
    # the tile sits around the block's middle particle
    mid = order[wp.min((tid // TILE_BLOCK) * TILE_BLOCK + TILE_BLOCK // 2, n_slots - 1)]
    tile_b = slot_instance(mid, n_vertex_slots, n_verts, n_tris)
    lo = stencil_base((slot_position(mid, n_vertex_slots, x, elem_x) - origin[tile_b]) / dx) - wp.vec3i(TILE_REACH)
    tile = tile_begin(tid, scratch)
    # the particle's P2G inputs; a vertex has no normal stress, an element no impulse
    b = slot_instance(slot, n_vertex_slots, n_verts, n_tris)
    m = float(0.0)
    vp = wp.vec3(0.0)
    cp = wp.mat33(0.0)
    impulse = wp.vec3(0.0)
    normal = wp.vec3(0.0)
    s = wp.vec3(0.0)
    if is_vertex:
        m = vertex_mass[slot]
        impulse = dt * xyz(vertex_force[slot])
        vp = v[slot]
        cp = affine[slot]
    else:
        e = slot - n_vertex_slots
        if carry_momentum != 0:
            cp = elem_grad[e]
            m = elem_mass[e]
            vp = elem_v[e]
        s = normal_stress[e] * (-dt * APIC_SCALE / (dx * dx))
        normal = d3[e]
    local = (slot_position(slot, n_vertex_slots, x, elem_x) - origin[b]) / dx
    base = stencil_base(local)
    fx = local - wp.vec3(float(base[0]), float(base[1]), float(base[2]))
    wts = bspline_weights(fx)
    if active:
        mark_stencil_blocks(block_flags, block_list, block_count, b, base, dims, block_dims, 0, 1)
    for q in range(27):
        n, w, dpos = stencil_node(b, base, fx, wts, q, dims, dx)
        n = wp.where(active, n, -1)
        # both, then a select: straight-line code in a warp that holds vertices and elements
        vertex_value = vertex_node_momentum(w, m, vp, cp, dpos, impulse)
        element_value = element_node_momentum(w, m, vp, cp, dpos, normal, s)
        value = xyzw(wp.where(is_vertex, vertex_value, element_value), w * m)
        tile_or_grid_add(tile, tile_entry(tile, b, tile_b, base + stencil_offset(q), lo, n), grid_mv, n, value, scratch)
    tile_flush(tid, tile, grid_mv, tile_b, lo, dims, scratch)


def morton_slot_order(rest_vertices: np.ndarray, faces: np.ndarray, cell: float) -> np.ndarray:
    """P2G slots (B*V vertices, then B*T elements) sorted by instance, then by the Morton code of
    their rest-pose cell (edge `cell`): a cloth keeps its neighbourhoods as it moves, so a run of
    slots stays a compact patch (p2g_particles_tiled's blocks)."""
    b, v = rest_vertices.shape[:2]
    centroids = rest_vertices[:, faces].mean(axis=2)  # (B, T, 3)
    points = np.concatenate([rest_vertices.reshape(-1, 3), centroids.reshape(-1, 3)])
    instance = np.concatenate([np.repeat(np.arange(b), v), np.repeat(np.arange(b), faces.shape[0])])
    code = morton_codes(points, cell)
    return np.lexsort((code, instance)).astype(np.int32)
