"""Grid node passes: clearing, and the fused per-node update (velocity, collider, attachment).

The node passes are the part of a substep whose cost follows the grid box, not the garment, so
they are fused into one launch per substep: `update_nodes` computes v = p/m + dt g, projects it
against the body collider, applies the attachment override, and zeroes the node's accumulators
for the next substep's P2G and splats (so no separate clearing pass runs; the solver only clears
explicitly after an allocation or an interrupted step). Empty nodes exit after three reads.
"""

import warp as wp

from .collider import project_on_body


@wp.kernel
def clear_grid(
    grid_mass: wp.array(dtype=float),
    grid_momentum: wp.array(dtype=wp.vec3),
    col_weight: wp.array(dtype=float),
    col_velocity: wp.array(dtype=wp.vec3),
    col_normal: wp.array(dtype=wp.vec3),
    att_weight: wp.array(dtype=float),
    att_velocity: wp.array(dtype=wp.vec3),
):
    n = wp.tid()
    grid_mass[n] = 0.0
    grid_momentum[n] = wp.vec3(0.0)
    col_weight[n] = 0.0
    col_velocity[n] = wp.vec3(0.0)
    col_normal[n] = wp.vec3(0.0)
    att_weight[n] = 0.0
    att_velocity[n] = wp.vec3(0.0)


@wp.kernel
def update_nodes(
    grid_mass: wp.array(dtype=float),
    grid_momentum: wp.array(dtype=wp.vec3),
    col_weight: wp.array(dtype=float),
    col_velocity: wp.array(dtype=wp.vec3),
    col_normal: wp.array(dtype=wp.vec3),
    att_weight: wp.array(dtype=float),
    att_velocity: wp.array(dtype=wp.vec3),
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
    """grid_velocity + project_collider + apply_attachment of the unfused step, then clear.
    att_weight is the attached vertices' B-spline-weighted mass at the node: the body velocity
    replaces the node's when that is at least override_share of the node's mass.

    The same launch moves the body to the end of the substep (thread n < len(body_x): x += dt v):
    the splats before it read the body at the start, the G2P after it at the end, and a substep
    saves a launch for it."""
    n = wp.tid()
    if n < body_x.shape[0]:
        body_x[n] = body_x[n] + dt * body_v[n]
    if n >= total_nodes:
        return
    m = grid_mass[n]
    ws = col_weight[n]
    wa = att_weight[n]
    if m <= 0.0 and ws <= 0.0 and wa <= 0.0:
        # no mass, no collider or attachment sample: v = 0; only element stress of a massless
        # stencil node (element_momentum=False) can have left momentum here
        grid_v[n] = wp.vec3(0.0)
        grid_momentum[n] = wp.vec3(0.0)
        return
    v = wp.vec3(0.0)
    if m > 1.0e-15:
        v = (grid_momentum[n] / m + dt * gravity) * wp.exp(-damping * dt)
    if ws > 0.0:
        v = project_on_body(v, col_normal[n], col_velocity[n], ws, body_friction, n // nodes_per_instance)
    if wa > 0.0 and wa >= override_share * m:
        v = att_velocity[n] / wa
    grid_v[n] = v
    grid_mass[n] = 0.0
    grid_momentum[n] = wp.vec3(0.0)
    col_weight[n] = 0.0
    col_velocity[n] = wp.vec3(0.0)
    col_normal[n] = wp.vec3(0.0)
    att_weight[n] = 0.0
    att_velocity[n] = wp.vec3(0.0)
