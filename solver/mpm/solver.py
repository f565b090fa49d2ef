"""MPMSolver: one explicit substep of the hybrid cloth MPM on a garment-following grid."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from . import collider as col
from . import element_transfer as et
from . import grid as gr
from . import kernels as k
from .model import Control, Model, State

# fault bits written by g2p_vertices
FAULT_NONFINITE = 1
FAULT_CFL = 2
FAULT_OUTSIDE_GRID = 4

GRID_BYTES_PER_NODE = 4 + 12 + 12 + 4 + 12 + 12 + 4 + 12  # mass, momentum, v, collider (3), attachment (2)


@dataclasses.dataclass
class SolverConfig:
    cfl: float = 0.4  # max fraction of a cell any particle or body sample travels in one substep
    elastic_cfl: float = 0.5  # fraction of the elastic wave crossing time of min(dx, edge length)
    margin_cells: int = 6  # empty cells around the garment's box on each side
    recenter_every: int = 10  # substeps between grid re-centrings (on the device, no sync)
    check_every: int = 50  # substeps between host checks that the grid is still large enough
    damping: float = 0.0  # grid velocity decay rate [1/s]; 0 = none (the reference has none)
    dense_box: tuple | None = None  # (lo, hi): fixed-cube grid (the reference layout) instead
    element_momentum: bool = True  # element particles carry their quarter mass too (Jiang 2017); see docs


class MPMSolver:
    """Explicit MLS/APIC MPM step (DESIGN.md step order) for a batch of cloth instances."""

    def __init__(self, model: Model, dx: float, config: SolverConfig | None = None):
        if not (dx > 0 and math.isfinite(dx)):
            raise ValueError(f"dx must be > 0, got {dx!r}")
        self.model = model
        self.dx = float(dx)
        self.config = config or SolverConfig()
        self.device = model.device
        b = model.n_instances
        self.origin = wp.zeros(b, dtype=wp.vec3, device=self.device)
        self.bounds_lo = wp.zeros((b, 3), dtype=float, device=self.device)
        self.bounds_hi = wp.zeros((b, 3), dtype=float, device=self.device)
        self.fault = wp.zeros(b, dtype=int, device=self.device)
        self.vertex_force = wp.zeros(b * model.n_verts, dtype=wp.vec3, device=self.device)
        self.normal_stress = wp.zeros(b * model.n_tris, dtype=wp.vec3, device=self.device)
        self.dims = (0, 0, 0)
        self.n_nodes = 0
        self.grid_reallocations = 0
        self.substeps_since_recenter = 0
        if self.config.dense_box is not None:
            lo, hi = (np.asarray(a, dtype=np.float64) for a in self.config.dense_box)
            dims = tuple(int(d) for d in np.ceil((hi - lo) / self.dx).astype(int) + 1)
            self._allocate(dims)
            self.origin.assign(np.tile(lo.astype(np.float32), (b, 1)))

    # ------------------------------------------------------------------ grid management

    def _allocate(self, dims):
        self.dims = tuple(int(d) for d in dims)
        n = self.dims[0] * self.dims[1] * self.dims[2]
        self.n_nodes = n
        total = n * self.model.n_instances
        dev = self.device
        self.grid_mass = wp.zeros(total, dtype=float, device=dev)
        self.grid_momentum = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.grid_v = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.col_weight = wp.zeros(total, dtype=float, device=dev)
        self.col_velocity = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.col_normal = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.att_weight = wp.zeros(total, dtype=float, device=dev)
        self.att_velocity = wp.zeros(total, dtype=wp.vec3, device=dev)
        self.grid_reallocations += 1

    def grid_bytes(self) -> int:
        return self.n_nodes * self.model.n_instances * GRID_BYTES_PER_NODE

    def particle_bytes(self) -> int:
        m = self.model
        return m.n_instances * (m.n_verts * (12 * 3 + 36 + 4) + m.n_tris * (12 * 4 + 36 + 4))

    def _measure_bounds(self, state: State):
        self.bounds_lo.fill_(1.0e30)
        self.bounds_hi.fill_(-1.0e30)
        wp.launch(k.particle_bounds, dim=len(state.x), inputs=[state.x, self.model.n_verts, self.bounds_lo, self.bounds_hi], device=self.device)

    def garment_bounds(self, state: State):
        """(lo, hi) host arrays (B, 3) of the garment's box."""
        self._measure_bounds(state)
        return self.bounds_lo.numpy().astype(np.float64), self.bounds_hi.numpy().astype(np.float64)

    def fit_grid(self, state: State, expected_growth: float = 0.0):
        """Host check once per frame: grow the grid if the garment's box (+margin) no longer fits.

        expected_growth [m] pads for how far the garment may spread before the next check.
        """
        if self.config.dense_box is not None:
            return
        lo, hi = self.garment_bounds(state)
        extent = (hi - lo).max(axis=0)
        pad = 2 * (self.config.margin_cells + 2) + 2 * math.ceil(expected_growth / self.dx)
        need = np.ceil(extent / self.dx).astype(int) + pad
        if any(n > d for n, d in zip(need, self.dims)):
            grow = np.maximum(need, (np.asarray(self.dims) * 1.25).astype(int))
            self._allocate(tuple(int(g) if d < n else int(d) for g, n, d in zip(grow, need, self.dims)))
        self.recenter(state, measure=False)

    def recenter(self, state: State, measure: bool = True):
        """Move each instance's grid to be centred on its garment (device only, no host sync)."""
        if self.config.dense_box is not None:
            return
        if measure:
            self._measure_bounds(state)
        wp.launch(
            k.centre_grid,
            dim=self.model.n_instances,
            inputs=[self.bounds_lo, self.bounds_hi, wp.vec3i(*self.dims), self.dx, self.origin],
            device=self.device,
        )
        self.substeps_since_recenter = 0

    def grid_box(self):
        """(lo, hi) host arrays (B, 3) of each instance's grid."""
        o = self.origin.numpy().astype(np.float64)
        return o, o + (np.asarray(self.dims) - 1) * self.dx

    # ------------------------------------------------------------------ step-size control

    def elastic_dt(self) -> float:
        """Largest dt resolving the elastic wave across min(dx, typical edge)."""
        h = min(self.dx, self.model.edge_scale)
        return self.config.elastic_cfl * h / max(self.model.wave_speed(), 1e-12)

    def max_dt(self, max_speed: float) -> float:
        """CFL: no particle or body point crosses more than cfl*dx in one substep."""
        v_dt = self.config.cfl * self.dx / max(max_speed, 1e-12)
        return min(v_dt, self.elastic_dt())

    # ------------------------------------------------------------------ the step

    def _clear(self):
        wp.launch(
            gr.clear_grid,
            dim=len(self.grid_mass),
            inputs=[self.grid_mass, self.grid_momentum, self.col_weight, self.col_velocity, self.col_normal, self.att_weight, self.att_velocity],
            device=self.device,
        )
        self.vertex_force.zero_()

    def transfer_p2g(self, state: State, dt: float):
        """Element stress, then P2G of vertex momentum + in-plane impulse and element stress."""
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        self._clear()
        if m.n_tris:
            wp.launch(
                k.element_stress,
                dim=m.n_instances * m.n_tris,
                inputs=[state.x, m.faces, state.d3, m.rest_inv, m.elem_volume, m.mu, m.lam, m.gamma, m.kappa, m.isotropic, m.n_verts, m.n_tris],
                outputs=[self.vertex_force, self.normal_stress],
                device=dev,
            )
        wp.launch(
            k.p2g_vertices,
            dim=m.n_instances * m.n_verts,
            inputs=[state.x, state.v, state.affine, m.vertex_mass, self.vertex_force, self.origin, dims, self.dx, dt, m.n_verts],
            outputs=[self.grid_mass, self.grid_momentum],
            device=dev,
        )
        if m.n_tris and self.config.element_momentum:
            wp.launch(
                et.p2g_element_momentum,
                dim=m.n_instances * m.n_tris,
                inputs=[state.x, state.v, m.faces, m.n_verts, state.elem_x, state.elem_v, m.elem_mass, self.origin, dims, self.dx, m.n_tris],
                outputs=[self.grid_mass, self.grid_momentum],
                device=dev,
            )
        if m.n_tris:
            wp.launch(
                k.p2g_element_stress,
                dim=m.n_instances * m.n_tris,
                inputs=[state.elem_x, state.d3, self.normal_stress, self.origin, dims, self.dx, dt, m.n_tris],
                outputs=[self.grid_momentum],
                device=dev,
            )

    def grid_update(self, state: State, control: Control | None, dt: float, gravity=None):
        """Grid velocity, body collider projection, attachment override."""
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        g = wp.vec3(*(m.gravity if gravity is None else gravity))
        wp.launch(k.grid_velocity, dim=len(self.grid_v), inputs=[self.grid_mass, self.grid_momentum, g, dt, self.config.damping], outputs=[self.grid_v], device=dev)
        if control is None:
            return
        if control.n_samples:
            wp.launch(
                col.splat_body_samples,
                dim=m.n_instances * control.n_samples,
                inputs=[control.sample_face, control.sample_bary, m.body_faces, control.body_x, control.body_v, self.origin, dims, self.dx, control.n_samples],
                outputs=[self.col_weight, self.col_velocity, self.col_normal],
                device=dev,
            )
            wp.launch(
                col.project_collider,
                dim=len(self.grid_v),
                inputs=[self.col_weight, self.col_velocity, self.col_normal, m.body_friction, self.n_nodes],
                outputs=[self.grid_v],
                device=dev,
            )
        if m.n_att:
            wp.launch(
                col.splat_attachment,
                dim=m.n_instances * m.n_att,
                inputs=[state.x, m.att_vertex, m.att_tri, m.att_bary, m.body_faces, control.body_v, self.origin, dims, self.dx, m.n_verts, m.n_att],
                outputs=[self.att_weight, self.att_velocity],
                device=dev,
            )
            wp.launch(col.apply_attachment, dim=len(self.grid_v), inputs=[self.att_weight, self.att_velocity], outputs=[self.grid_v], device=dev)

    def transfer_g2p(self, state_in: State, state_out: State, control: Control | None, dt: float):
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        v_max = self.dx / max(dt, 1e-30)  # beyond this a particle leaves its B-spline support
        wp.launch(
            k.g2p_vertices,
            dim=m.n_instances * m.n_verts,
            inputs=[state_in.x, state_in.v, self.grid_v, self.origin, dims, self.dx, dt, v_max, m.n_verts],
            outputs=[state_out.x, state_out.v, state_out.affine, self.fault],
            device=dev,
        )
        if m.n_att and control is not None:
            wp.launch(
                col.follow_attachment,
                dim=m.n_instances * m.n_att,
                inputs=[m.att_vertex, m.att_tri, m.att_bary, m.body_faces, control.body_x, control.body_v, dt, m.n_verts, m.n_att],
                outputs=[state_out.x, state_out.v],
                device=dev,
            )
        if m.n_tris:
            wp.launch(
                k.update_elements,
                dim=m.n_instances * m.n_tris,
                inputs=[
                    state_out.x, state_out.v, m.faces, state_in.elem_x, state_in.d3, m.rest_inv, m.gamma, m.kappa, m.friction, m.isotropic,
                    self.grid_v, self.origin, dims, self.dx, dt, m.n_verts, m.n_tris,
                ],
                outputs=[state_out.elem_x, state_out.elem_v, state_out.d3],
                device=dev,
            )

    def step(self, state_in: State, state_out: State, control: Control | None, dt: float):
        """One substep: state_in -> state_out. The grid must have been placed (fit_grid)."""
        if self.n_nodes == 0:
            self.fit_grid(state_in)
        elif self.substeps_since_recenter >= self.config.recenter_every:
            self.recenter(state_in)
        self.transfer_p2g(state_in, dt)
        self.grid_update(state_in, control, dt)
        self.transfer_g2p(state_in, state_out, control, dt)
        self.substeps_since_recenter += 1

    def advance_control(self, control: Control, dt: float):
        if len(control.body_x):
            wp.launch(col.advance_body, dim=len(control.body_x), inputs=[control.body_x, control.body_v, dt], device=self.device)

    def read_faults(self, reset: bool = True) -> np.ndarray:
        f = self.fault.numpy().copy()
        if reset:
            self.fault.zero_()
        return f
