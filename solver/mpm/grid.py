"""Grid node passes: clearing, and the fused per-node update (velocity, collider, attachment).

The node passes are the part of a substep whose cost follows the grid box, not the garment, so
they are fused into one launch per substep: `update_nodes` computes v = p/m + dt g, projects it
against the body collider, applies the attachment override, and zeroes the node's accumulators
for the next substep's P2G and splats (so no separate clearing pass runs; the solver only clears
explicitly after an allocation or an interrupted step). Empty nodes exit after one 16-byte read.
"""

import warp as wp

from .collider import project_on_body
from .kernels import xyz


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
    nodes_per_instance: int,
    gravity: wp.vec3,
    dt: float,
    damping: float,
    override_share: float,
    total_nodes: int,
    body_v: wp.array(dtype=wp.vec3),
    grid_v: wp.array(dtype=wp.vec3),
    body_x: wp.array(dtype=wp.vec3),
):
    """grid velocity + collider projection + attachment override of the unfused step, then clear.
    The accumulators are float4 (xyz, w): grid_mv momentum and mass, col_vw the collider samples'
    weighted velocity and weight, col_n their weighted normal, att_vw the attached vertices'
    B-spline-weighted mass times body velocity and that mass: the body velocity replaces the
    node's when that mass is at least override_share of the node's.

    Only nodes with garment mass can hold collider or attachment sums (the collider splats to
    massed nodes only; an attached vertex's stencil nodes get its mass), so an empty node is
    told by its mass alone.

    The same launch moves the body to the end of the substep (thread n < len(body_x): x += dt v):
    the splats before it read the body at the start, the G2P after it at the end, and a substep
    saves a launch for it."""
    n = wp.tid()
    if n < body_x.shape[0]:
        body_x[n] = body_x[n] + dt * body_v[n]
    if n >= total_nodes:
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
        v = project_on_body(v, xyz(col_n[n]), xyz(cw), cw[3], body_friction, n // nodes_per_instance)
        col_vw[n] = wp.vec4(0.0)
        col_n[n] = wp.vec4(0.0)
    aw = att_vw[n]
    if aw[3] > 0.0:
        if aw[3] >= override_share * m:
            v = xyz(aw) / aw[3]
        att_vw[n] = wp.vec4(0.0)
    grid_v[n] = v
    grid_mv[n] = wp.vec4(0.0)
