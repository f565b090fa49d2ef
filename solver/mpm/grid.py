"""Per-substep grid clearing in one launch (the step is launch-bound at small garments on GPU)."""

import warp as wp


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
