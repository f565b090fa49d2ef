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
from .kernels import BLOCK, xyz

# no kernel here is differentiated (the physics fit is derivative-free): skip the adjoints
wp.set_module_options({"enable_backward": False})


@wp.kernel
def clear_grid(
    grid_mv: wp.array(dtype=wp.vec4),
    col_vw: wp.array(dtype=wp.vec4),
    col_n: wp.array(dtype=wp.vec4),
    att_vw: wp.array(dtype=wp.vec4),
):
    n = wp.tid()
    grid_mv[n] = wp.vec4(0.0)
    col_vw[n] = wp.vec4(0.0)
    col_n[n] = wp.vec4(0.0)
    att_vw[n] = wp.vec4(0.0)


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
    body_v: wp.array(dtype=wp.vec3),
    grid_v: wp.array(dtype=wp.vec3),
    body_x: wp.array(dtype=wp.vec3),
    stale_flags: wp.array(dtype=int),
):
    """grid velocity + collider projection + attachment override of the unfused step, then clear.
    The accumulators are float4 (xyz, w): grid_mv momentum and mass, col_vw the collider samples'
    weighted velocity and weight, col_n their weighted normal, att_vw the attached vertices'
    B-spline-weighted mass times body velocity and that mass: the body velocity replaces the
    node's when that mass is at least override_share of the node's.

    Only nodes with garment mass can hold collider or attachment sums (the collider splats to
    massed nodes only; an attached vertex's stencil nodes get its mass), so an empty node is
    told by its mass alone.

    With use_blocks (CUDA), thread t handles node t % BLOCK^3 of node block t // BLOCK^3, and
    only blocks that this substep's P2G flagged (block_flags) do work: every node with a sum lies in one, and every
    node a particle reads next (G2P, element update) too. Thread 0 of a block also clears that
    block's flag in stale_flags, the other of the two flag arrays (the previous substep's; the
    solver swaps them each substep), so no thread clears a flag that another still reads.
    Without (CPU: a tight box, and index arithmetic costs more there than the empty nodes),
    thread t is node t.

    The same launch moves the body to the end of the substep (thread t < len(body_x): x += dt v):
    the splats before it read the body at the start, the G2P after it at the end, and a substep
    saves a launch for it."""
    t = wp.tid()
    if t < body_x.shape[0]:
        body_x[t] = body_x[t] + dt * body_v[t]
    n = t
    b = int(0)
    if use_blocks != 0:
        blk = t // (BLOCK * BLOCK * BLOCK)
        if blk >= total_blocks:
            return
        local = t - blk * (BLOCK * BLOCK * BLOCK)
        if local == 0:
            stale_flags[blk] = 0
        if block_flags[blk] == 0:
            return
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
            return
        n = ((b * dims[0] + gi) * dims[1] + gj) * dims[2] + gk
    elif n >= grid_mv.shape[0]:
        return
    mv = grid_mv[n]
    m = mv[3]
    if m <= 0.0:
        # v = 0; only element stress of a massless stencil node (element_momentum=False) can
        # have left momentum here
        grid_v[n] = wp.vec3(0.0)
        if mv[0] != 0.0 or mv[1] != 0.0 or mv[2] != 0.0:
            grid_mv[n] = wp.vec4(0.0)
        return
    v = wp.vec3(0.0)
    if m > 1.0e-15:
        v = (xyz(mv) / m + dt * gravity) * wp.exp(-damping * dt)
    cw = col_vw[n]
    if cw[3] > 0.0:
        if use_blocks == 0:
            b = n // (dims[0] * dims[1] * dims[2])
        v = project_on_body(v, xyz(col_n[n]), xyz(cw), cw[3], body_friction, b)
        col_vw[n] = wp.vec4(0.0)
        col_n[n] = wp.vec4(0.0)
    aw = att_vw[n]
    if aw[3] > 0.0:
        if aw[3] >= override_share * m:
            v = xyz(aw) / aw[3]
        att_vw[n] = wp.vec4(0.0)
    grid_v[n] = v
    grid_mv[n] = wp.vec4(0.0)
