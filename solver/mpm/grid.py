"""Grid node passes: clearing, and the fused per-node update (velocity, collider, attachment).

The node passes are the part of a substep whose cost follows the grid box, not the garment, so
they are fused into one launch per substep: `update_nodes` computes v = p/m + dt g, projects it
against the body collider, applies the attachment override, and zeroes the node's accumulators
for the next substep's P2G and splats (so no separate clearing pass runs; the solver only clears
explicitly after an allocation or an interrupted step). It visits only the node blocks that
P2G flagged; an empty node there exits after one 16-byte read.
"""

import warp as wp

from .collider import project_on_body
from .kernels import BLOCK, load_vec4, store_vec4, xyz, xyzw
from .launch_chain import chain_wait

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})


@wp.kernel
def clear_grid(
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
    att_vw: wp.array(dtype=wp.vec4),
):
    chain_wait()  # before any memory access (launch_chain)
    n = wp.tid()
    grid_mv[n] = wp.vec4(0.0)
    col_vw[n] = wp.vec4(0.0)
    col_n[n] = wp.vec4(0.0)
    att_vw[n] = wp.vec4(0.0)


@wp.func
def update_node(
    n: int,
    b: int,
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
    att_vw: wp.array(dtype=wp.vec4),
    body_friction: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    damping: float,
    override_share: float,
    dims: wp.vec3i,
    grid_v: wp.array(dtype=wp.vec4),
):
    """Node n of instance b (-1: found from n when needed, which is rarely): velocity, collider
    projection, attachment override, then clear."""
    mv = load_vec4(grid_mv, n)
    m = mv[3]
    if m <= 0.0:
        # v = 0; only element stress of a massless stencil node (element_momentum=False) can
        # have left momentum here
        store_vec4(grid_v, n, wp.vec4(0.0))
        if mv[0] != 0.0 or mv[1] != 0.0 or mv[2] != 0.0:
            store_vec4(grid_mv, n, wp.vec4(0.0))
        return
    v = wp.vec3(0.0)
    if m > 1.0e-15:
        v = (xyz(mv) / m + dt * gravity) * wp.exp(-damping * dt)
    cw = load_vec4(col_vw, n)
    if cw[3] > 0.0:
        inst = b
        if inst < 0:
            inst = n // (dims[0] * dims[1] * dims[2])
        v = project_on_body(v, xyz(load_vec4(col_n, n)), xyz(cw), cw[3], body_friction, inst)
        store_vec4(col_vw, n, wp.vec4(0.0))
        store_vec4(col_n, n, wp.vec4(0.0))
    aw = load_vec4(att_vw, n)
    if aw[3] > 0.0:
        if aw[3] >= override_share * m:
            v = xyz(aw) / aw[3]
        store_vec4(att_vw, n, wp.vec4(0.0))
    store_vec4(grid_v, n, xyzw(v, 0.0))
    store_vec4(grid_mv, n, wp.vec4(0.0))


@wp.func
def block_node(blk: int, local: int, dims: wp.vec3i, block_dims: wp.vec3i):
    """(flat node index or -1 past the grid's edge, instance) of node `local` of node block blk."""
    bk = blk % block_dims[2]
    rest = blk // block_dims[2]
    bj = rest % block_dims[1]
    rest = rest // block_dims[1]
    bi = rest % block_dims[0]
    b = rest // block_dims[0]
    gi = bi * BLOCK + local // (BLOCK * BLOCK)
    gj = bj * BLOCK + (local // BLOCK) % BLOCK
    gk = bk * BLOCK + local % BLOCK
    if gi >= dims[0] or gj >= dims[1] or gk >= dims[2]:
        return -1, b
    return ((b * dims[0] + gi) * dims[1] + gj) * dims[2] + gk, b


@wp.kernel
def update_nodes(
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
    att_vw: wp.array(dtype=wp.vec4),
    body_friction: wp.array(dtype=float),
    gravity: wp.vec3,
    dt: float,
    damping: float,
    override_share: float,
    dims: wp.vec3i,
    block_dims: wp.vec3i,
    total_blocks: int,
    use_blocks: int,
    block_flags: wp.array(dtype=int),
    block_list: wp.array(dtype=int),
    block_base: wp.array(dtype=wp.vec4i),
    block_count: wp.array(dtype=int),
    n_threads: int,
    body_v: wp.array(dtype=wp.vec3),
    grid_v: wp.array(dtype=wp.vec4),
    body_x: wp.array(dtype=wp.vec3),
    stale_flags: wp.array(dtype=int),
    spare_count: wp.array(dtype=int),
):
    """grid velocity + collider projection + attachment override of the unfused step, then clear.
    The accumulators are float4 (xyz, w): grid_mv momentum and mass, col_vw the collider samples'
    weighted velocity and weight, col_n their weighted normal, att_vw the attached vertices'
    B-spline-weighted mass times body velocity and that mass: the body velocity replaces the
    node's when that mass is at least override_share of the node's.

    Only nodes with garment mass can hold collider or attachment sums (the collider splats to
    massed nodes only; an attached vertex's stencil nodes get its mass), so an empty node is
    told by its mass alone.

    use_blocks = 0 (CPU: a tight box, and index arithmetic costs more there than the empty
    nodes): thread t is node t.
    use_blocks = 1 (CUDA): thread t handles node t % BLOCK^3 of node block t // BLOCK^3, and only
    blocks that this substep's P2G flagged (block_flags) do work: every node with a sum lies in
    one, and every node a particle reads next (G2P, element update) too. Thread 0 of a block also
    clears that block's flag in stale_flags, the other of the two flag arrays (the previous
    substep's; the solver swaps them each substep), so no thread clears a flag that another
    still reads.
    use_blocks = 2 (SolverConfig.block_list): the n_threads threads walk the block_count[0]
    blocks P2G listed (block_list, with each block's instance and first node in block_base),
    BLOCK^3 nodes each, and clear each listed block's flag (P2G reads flags, this pass does
    not); thread 0 zeroes spare_count, the other list's count, for the next P2G. The launch
    does not grow with the box.

    The same launch moves the body to the end of the substep (thread t < len(body_x): x += dt v):
    the splats before it read the body at the start, the G2P after it at the end, and a substep
    saves a launch for it."""
    chain_wait()  # before any memory access (launch_chain)
    t = wp.tid()
    if t < body_x.shape[0]:
        body_x[t] = body_x[t] + dt * body_v[t]
    cells = BLOCK * BLOCK * BLOCK
    if use_blocks == 2:
        if t == 0:
            spare_count[0] = 0
        u = t
        work = block_count[0] * cells
        while u < work:
            slot = u // cells
            local = u - slot * cells
            if local == 0:
                block_flags[block_list[slot]] = 0
            first = block_base[slot]  # instance, first node of the block (P2G wrote it with the list)
            gi = first[1] + local // (BLOCK * BLOCK)
            gj = first[2] + (local // BLOCK) % BLOCK
            gk = first[3] + local % BLOCK
            if gi < dims[0] and gj < dims[1] and gk < dims[2]:
                update_node(((first[0] * dims[0] + gi) * dims[1] + gj) * dims[2] + gk, first[0], grid_mv, col_vw, col_n, att_vw,
                            body_friction, gravity, dt, damping, override_share, dims, grid_v)
            u += n_threads
        return
    if use_blocks != 0:
        blk = t // cells
        if blk >= total_blocks:
            return
        local = t - blk * cells
        if local == 0:
            stale_flags[blk] = 0
        if block_flags[blk] == 0:
            return
        n, b = block_node(blk, local, dims, block_dims)
        if n >= 0:
            update_node(n, b, grid_mv, col_vw, col_n, att_vw, body_friction, gravity, dt, damping, override_share, dims, grid_v)
        return
    if t < grid_mv.shape[0]:
        update_node(t, -1, grid_mv, col_vw, col_n, att_vw, body_friction, gravity, dt, damping, override_share, dims, grid_v)
