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
from .launch_chain import chain_compiled, link_kernel_chain
from .model import Control, Model, State

# fault bits written by g2p_vertices
FAULT_NONFINITE = 1
FAULT_CFL = 2
FAULT_OUTSIDE_GRID = 4

# captured substep chunks kept per solver (run_substeps): a frame's chunk, and the shorter last one
MAX_CACHED_GRAPHS = 4
# threads an instance of the garment-bounds reduction on CUDA (a multiple of 32: warp shuffles)
BOUNDS_THREADS = 1024
assert BOUNDS_THREADS % 32 == 0
# the kernels that call launch_chain.chain_wait() first: edges between them in a captured chunk
# may be programmatic (SolverConfig.chain_launches)
CHAINED_KERNELS = (et.p2g_particles, col.splat_body, col.prepare_samples, gr.update_nodes, gr.clear_grid, k.g2p_vertices,
                   k.update_elements, k.element_stress, k.particle_bounds, k.centre_grid)
GRID_BYTES_PER_NODE = 16 + 12 + 16 + 16 + 16  # momentum+mass, v, collider velocity+weight, collider normal, attachment
# Above this many nodes an instance's grid is a setting mistake (a dx far below the garment's
# scale), not a scene: 2^27 nodes is 512^3, 10 GB of grid, ~850 nodes across a 1 m box at dx
# extent/100's finest useful value; Warp's int32 indexing also ends at 2^31 nodes over a batch.
MAX_GRID_NODES = 1 << 27


class GridTooLarge(ValueError):
    """The grid the scene needs at this dx is beyond MAX_GRID_NODES: a setting problem."""

    bad_input = True  # the pipeline reports it as a bad setting (exit 2), not a crash


@dataclasses.dataclass
class SolverConfig:
    cfl: float = 0.4  # max fraction of a cell any particle or body sample travels in one substep
    elastic_cfl: float = 0.5  # fraction of the elastic wave crossing time (see MPMSolver.elastic_dt)
    elastic_length: str = "min"  # "min": min(dx, edge) / c_max (default); "split": membrane over the edge, normal over dx (measured unstable, docs)
    # Empty cells around the garment's box on each side (beyond the 2-cell B-spline stencil) and
    # substeps between grid re-centrings (device only, no sync). Between two re-centrings a
    # particle moves <= recenter_every cells (G2P clamps speed to dx/dt), so margin_cells >=
    # recenter_every keeps every stencil inside the grid. None = per device: CPU 3 and 2 (node
    # passes cost per node: keep the box tight, re-centring is cheap); CUDA 6 and 40, which
    # breaks that bound on purpose: there check_every 0 pads the box for the whole frame's motion
    # at the frame's starting speed (simulate_garment), so the re-centring only follows what the
    # garment gains within a frame, and a frame that still reaches the edge is run again (H100,
    # 2026-12-21, full 8-frame runs alternated 3 times: 40 -0.24 ms a frame against 10, 400
    # -0.20; bench/GPU_NOTES.md).
    margin_cells: int | None = None
    recenter_every: int | None = None
    # Substeps between host checks that the grid is still large enough (each one waits for the
    # device). 0: no check inside a frame; the grid is sized at the frame's start for the whole
    # frame's growth, and a frame whose garment still reaches the grid's edge (G2P's
    # outside-grid fault) is run again from its start on a grown grid (simulate_garment). None =
    # per device: CPU 50 (a grid padded for a whole frame's growth costs the CPU's node passes
    # more than the checks do), CUDA 0 (H100: 33.8 -> 31.4 ms a frame alone; 31.6 -> 28.7 with
    # fused_stress on; bench/GPU_NOTES.md, 2026-12-21).
    check_every: int | None = None
    damping: float = 0.0  # grid velocity decay rate [1/s]; 0 = none (the reference has none)
    dense_box: tuple | None = None  # (lo, hi): fixed-cube grid (the reference layout) instead
    element_momentum: bool = True  # element particles carry their quarter mass too (Jiang 2017); see docs
    cull_samples: bool = True  # splat only body samples that can reach garment-occupied nodes this frame
    merge_samples: bool = True  # one splat per distinct surface point (shared corners/edges merged)
    cuda_graphs: bool = True  # on CUDA, capture a chunk of substeps once and replay it (run_substeps)
    # Impose the body's velocity on grid nodes whose mass is at least this share attached
    # vertices'. 0 overrides every node an attached vertex touches: those nodes then drop the
    # edge forces of the free vertices next to the band, and a fast spin tore the band
    # (full-scale stress fast_spin: 7.4x rest; docs/solver.md). Nodes dominated by the band keep
    # the override (a clean pinned boundary: the hanging-strip convergence tests need it).
    attachment_override_share: float = 0.5
    # Threads that share one particle's 27-node scatter in P2G (see kernels.py). None = per
    # device: CPU 1 (the plain loop; its threads run one after another), CUDA 9 (H100, late on
    # 2026-12-21, since P2G marks its blocks after its atomics: full runs alternated 3 times,
    # 21.98 -> 21.83 ms a frame against 8; before that change 8 had been 0.34 and 0.44 faster
    # than 9; 6 +0.1, 7 +1.1, 27 and 3 several ms slower; bench/GPU_NOTES.md).
    stencil_lanes: int | None = None
    # Threads that share one body sample's (or attached vertex's) scatter in the body splat.
    # None = per device: CUDA 9 (H100, 2026-12-21: 27 lanes +1.2 to +1.8 ms a frame, 18 +0.9 to
    # +3.3, 8 +0.2, 6 -0.1, 3 -0.1 to +6.4 (the last before the splat read prepared samples)),
    # CPU stencil_lanes.
    splat_lanes: int | None = None
    # An axis of the grid that no longer fits grows to max(need, growth_factor x its size).
    # Each growth is a new allocation and so a new CUDA graph capture (on an H100 6 captures in 8
    # frames of the bench dress at 1.1, bench/host_profile.py); a larger factor grows less often
    # but makes the box, and a node pass that visits every box node, larger (block_list does not).
    # None = per device: CUDA 1.3 (with block_list, above), CPU 1.1 (its node pass costs per node).
    growth_factor: float | None = None
    # Largest distance between neighbouring body collider samples along a face edge, in dx: a
    # face longer than this splats several samples (collider.face_samples). 1.5 (was 0.5, then
    # 1.0): on the demo skirt at dx 2 cm 1.5 splats 2.6x fewer samples than 1.0 (the mannequin's
    # vertices alone: every edge is shorter than 3 cm), the substep loop runs 1.5x faster on the
    # CPU, and its CD against the finest setting is the same to 4 digits with no vertex inside the
    # body (bench_solver.py's sample_spacing part, docs/solver.md). A node's collider values are
    # weighted means over the samples within its 1.5 dx support, so 1.5 dx apart still reach it.
    collider_sample_spacing: float = 1.5
    # Threads per particle in the gathers (G2P, element update): 1 = a thread a particle (the
    # measured path); 32 (CUDA only) = one warp a particle, each thread reads one stencil node
    # and warp shuffles add them. 32 measured 1.7x slower on an H100 (2026-12-21: 48.6 against
    # 28.7 ms a frame; a tile_sum version was slower on an H200 too, bench/GPU_NOTES.md).
    gather_block: int = 1
    # gather_block 1: write a gather's 27 loads before its sums, so that all are in flight at
    # once (kernels.apic_gather; the same sums in the same order). Off: slower on an H100 (late
    # on 2026-12-21, full runs alternated 3 times: 22.42 against 21.98 ms a frame without it;
    # the variant over the same frames +0.5 ms), although two thirds of G2P's stalls wait on
    # its loads: the compiler's own interleaving keeps more of the arithmetic beside them.
    gather_prefetch: bool = False
    # The node pass visits only the 4^3-node blocks that P2G flagged (grid.update_nodes). None =
    # per device: CUDA on (the moving box is mostly empty), CPU off (its box is tight, and the
    # block index arithmetic made the CPU node pass 2x slower on the demo skirt).
    node_blocks: bool | None = None
    # With node_blocks: P2G also lists the blocks it flags (a compare-and-swap on each flag), and
    # the node pass walks that list with a fixed number of threads instead of launching a thread
    # for every node of the box (most of which only read an unset flag and leave), so the node
    # pass no longer costs by box size. None = per device: CUDA on, with growth_factor 1.3 (H100,
    # interleaved in one call: 28.5 -> 27.9 ms a frame, median of 3; alone it measured no gain,
    # 33.8 -> 34.0; bench/GPU_NOTES.md 2026-12-21), CPU off (no node_blocks there).
    block_list: bool | None = None
    # block_list: the node pass runs this many node blocks' threads at once (a loop takes the
    # rest): 4096 x 64 threads is about one wave of an H100; the bench dress lists 2-3 thousand
    listed_blocks_in_flight: int = 4096
    # Each axis of the first grid box is this factor larger than the garment needs (later growths
    # get growth_factor): each growth is a new allocation and so a new graph capture, host time
    # in the middle of a frame (the bench dress grew its box at frames 1 and 6 of 8 with 1.0,
    # and frame 6 took 33 ms against 27-28 for its neighbours on an H100), while with block_list
    # a larger box costs the substeps nothing. None = per device: CUDA 1.6, CPU 1.0 (there the
    # node pass costs per box node).
    first_box_headroom: float | None = None
    # Merged collider samples: one launch a substep computes each active sample's point,
    # velocity and normal sum once (collider.prepare_samples), and the splat's lanes read them;
    # without, every lane of a sample that reaches garment mass sums the face normals itself (up
    # to `stencil_lanes` times a sample). Same values either way. In line, before the splat, it
    # gave nothing on an H100 (2026-12-21: +0.3 and -0.3 ms a frame in two calls); on CUDA
    # overlap_prepare (below) prepares them anyway, on a second stream, whatever this says.
    prepared_samples: bool = False
    # On CUDA, compute those per-sample values (prepared_samples) on a second stream of the
    # captured graph: a substep's body samples depend only on the body, which the previous
    # substep's node pass moved, so their preparation runs beside that substep's G2P and element
    # update and this substep's P2G, kernels that fill a few percent of the card, and the splat
    # after P2G only reads them. Same values as prepared_samples. None = per device: CUDA on,
    # CPU off (one thread runs every kernel there; prepared_samples alone decides).
    overlap_prepare: bool | None = None
    # The element update of a substep also computes the element stress of its result, which the
    # next substep's P2G needs (one launch and one memset less a substep); element_stress then
    # runs only for a state that no substep produced (the first, or one the caller swapped in).
    # None = per device: CUDA on (H100, one thread a particle: 33.8 -> 31.5 ms a frame alone,
    # 30.6 -> 28.7 with check_every 0; bench/GPU_NOTES.md, 2026-12-21; with gather_block=32
    # only lane 0 runs the stress, which cost 4.7 ms/frame on an H200), CPU off (there the
    # launch it saves costs nothing, and the CPU results stay those of the plain step order).
    fused_stress: bool | None = None
    # CUDA threads per block of the kernels that run a thread a particle (G2P, element update,
    # element stress, prepared samples): with Warp's 256, the bench dress's 10k vertices filled
    # 40 blocks, i.e. 40 of an H100's 132 multiprocessors, and these kernels wait on memory
    # latency, which more multiprocessors hide in parallel. 64 spreads them over all of them;
    # on an H100 32, 128 and 256 measured within 1 ms a frame of it (2026-12-21). CPU: unused.
    particle_block: int = 64
    # simulate_garment renumbers the garment's vertices and triangles in a Morton order of the
    # rest pose (results come back in the caller's order): neighbouring threads of every
    # particle kernel then read and write neighbouring grid nodes (bench/count_tile_reuse.py on
    # the bench dress: a warp's gathers touch 149 instead of 179 32-byte sectors for vertices,
    # 106 instead of 179 for elements), so they hit sectors a neighbour already fetched. Changes
    # only the float order of the P2G sums on the CPU. Off: on an H100 it gave 35.4 -> 33.8 ms a
    # frame on the old defaults but nothing on today's (28.5 without it against 28.7 with it,
    # bench/GPU_NOTES.md 2026-12-21): the gathers it helps wait on latency, not on sectors.
    morton_particles: bool = False
    # CUDA graphs: the edges between the substep kernels of a captured chunk are programmatic
    # (Hopper's programmatic dependent launch, solver/mpm/launch_chain.py): the next kernel's
    # blocks are dispatched while the one before drains and wait on the device for it, instead
    # of the launch starting after it. Needs a target of sm_90 or later (checked on the device:
    # off elsewhere; the CPU runs no graphs). CUDA default since 2026-12-22: 21.19 -> 19.67 ms a
    # frame on an H100 (bench dress, medians of 3 alternated runs, bench/GPU_NOTES.md);
    # tests/solver/test_cuda.py holds its check against plain launches.
    chain_launches: bool | None = None
    # simulate_garment queues frame n + 1 (set-up and substeps) before it takes frame n's
    # result, from bounds on that result (speed, box), so the host's per-frame work runs while
    # the device runs frame n. Taken only where every bound holds (else frame n + 1 runs again
    # from its start on the exact values), so the results are those of the plain loop. Needs
    # check_every 0 (the CUDA default), a grid that can grow, the run's merged samples. CUDA
    # default since 2026-12-22: 21.19 -> 20.61 ms a frame alone, 19.67 -> 19.21 with
    # chain_launches (H100, bench/GPU_NOTES.md). Off on the CPU, whose kernels run in the launch
    # (nothing to overlap).
    pipeline_frames: bool | None = None

    def resolved(self, cuda: bool) -> "SolverConfig":
        """This config with every per-device None replaced by the value for a CUDA device or
        the CPU (the comments above give each choice and the measurement behind it)."""
        def pick(value, on_cuda, on_cpu):
            return value if value is not None else (on_cuda if cuda else on_cpu)

        node_blocks = bool(pick(self.node_blocks, True, False))
        return dataclasses.replace(
            self,
            margin_cells=int(pick(self.margin_cells, 6, 3)),
            recenter_every=int(pick(self.recenter_every, 40, 2)),
            check_every=int(pick(self.check_every, 0, 50)),
            stencil_lanes=int(pick(self.stencil_lanes, 9, 1)),
            splat_lanes=int(pick(self.splat_lanes, 9, self.stencil_lanes if self.stencil_lanes is not None else 1)),
            node_blocks=node_blocks,
            block_list=bool(pick(self.block_list, True, False)) and node_blocks,
            fused_stress=bool(pick(self.fused_stress, True, False)),
            growth_factor=float(pick(self.growth_factor, 1.3, 1.1)),
            overlap_prepare=bool(pick(self.overlap_prepare, True, False)) and cuda,
            first_box_headroom=float(pick(self.first_box_headroom, 1.6, 1.0)),
            chain_launches=bool(pick(self.chain_launches, True, False)) and cuda,
            pipeline_frames=bool(pick(self.pipeline_frames, True, False)),
        )


class MPMSolver:
    """Explicit MLS/APIC MPM step (DESIGN.md step order) for a batch of cloth instances."""

    def __init__(self, model: Model, dx: float, config: SolverConfig | None = None):
        if not (dx > 0 and math.isfinite(dx)):
            raise ValueError(f"dx must be > 0, got {dx!r}")
        self.model = model
        self.dx = float(dx)
        self.device = model.device
        cuda = wp.get_device(self.device).is_cuda
        self.config = (config or SolverConfig()).resolved(cuda)
        self.margin_cells = self.config.margin_cells
        self.recenter_every = self.config.recenter_every
        self.lanes = self.config.stencil_lanes
        if not 1 <= self.lanes <= 27:
            raise ValueError(f"stencil_lanes must be in 1..27, got {self.lanes}")
        self.splat_lanes = self.config.splat_lanes
        if not 1 <= self.splat_lanes <= 27:
            raise ValueError(f"splat_lanes must be in 1..27, got {self.splat_lanes}")
        if not self.config.first_box_headroom >= 1.0:
            raise ValueError(f"first_box_headroom must be >= 1, got {self.config.first_box_headroom}")
        if self.config.listed_blocks_in_flight < 1:
            raise ValueError(f"listed_blocks_in_flight must be >= 1, got {self.config.listed_blocks_in_flight}")
        if not self.config.growth_factor > 1.0:
            raise ValueError(f"growth_factor must be > 1, got {self.config.growth_factor}")
        self.gather_block = int(self.config.gather_block)
        if self.gather_block not in (1, 32):
            raise ValueError(f"gather_block must be 1 or 32, got {self.gather_block}")
        if self.gather_block == 32 and not cuda:
            raise ValueError(f"gather_block=32 (a warp a particle) needs a CUDA device, not {self.device}")
        if not (32 <= self.config.particle_block <= 1024 and self.config.particle_block % 32 == 0):
            raise ValueError(f"particle_block must be a multiple of 32 in 32..1024, got {self.config.particle_block}")
        # launch options of the thread-a-particle kernels (CUDA only; the CPU runs threads in turn)
        self._particle_launch = {"block_dim": int(self.config.particle_block)} if cuda else {}
        self.node_blocks = self.config.node_blocks
        self._no_body_x = wp.zeros(0, dtype=wp.vec3, device=self.device)
        self._no_index = wp.zeros(0, dtype=int, device=self.device)
        self._no_vec4 = wp.zeros(0, dtype=wp.vec4, device=self.device)
        self._sample_values = None  # (point, velocity + face count, normal sum) per merged sample slot (prepared_samples)
        # overlap_prepare: the stream the samples are prepared on, and whether a preparation for
        # the next splat is in flight there (run_substeps issues them inside its captures)
        self._prepare_stream = wp.Stream(self.device) if self.config.overlap_prepare else None
        self._prepare_pending = False
        b = model.n_instances
        self.origin = wp.zeros(b, dtype=wp.vec3, device=self.device)
        self.bounds_lo = wp.zeros((b, 3), dtype=float, device=self.device)
        self.bounds_hi = wp.zeros((b, 3), dtype=float, device=self.device)
        self.fault = wp.zeros(b, dtype=int, device=self.device)
        self.vertex_force = wp.zeros(b * model.n_verts, dtype=wp.vec4, device=self.device)  # xyz force, w unused (vector atomics)
        self.normal_stress = wp.zeros(b * model.n_tris, dtype=wp.vec3, device=self.device)
        self.elem_grad = wp.zeros(b * model.n_tris, dtype=wp.mat33, device=self.device)  # FEM velocity gradient (element P2G)
        self.dims = (0, 0, 0)
        self.n_nodes = 0
        self.grid_reallocations = 0
        self.substeps_since_recenter = 0
        self._accumulators_clean = True
        self._stress_of = None  # the State whose element forces vertex_force etc. hold (fused_stress)
        self._graphs = {}  # key -> wp.Graph of captured substep chunks (CUDA only; a few, see run_substeps)
        self.graph_captures = 0
        self.graph_launches = 0
        self.chained_edges = 0  # programmatic edges made in the captured chunks (chain_launches)
        self._cuda = cuda
        self._chain_keys = None
        if self.config.chain_launches and self.config.cuda_graphs and chain_compiled(self.device):
            self._chain_keys = {kern.key for kern in CHAINED_KERNELS}
        if self.config.dense_box is not None:
            lo, hi = (np.asarray(a, dtype=np.float64) for a in self.config.dense_box)
            dims = tuple(int(d) for d in np.ceil((hi - lo) / self.dx).astype(int) + 1)
            self._allocate(dims)
            self.origin.assign(np.tile(lo.astype(np.float32), (b, 1)))

    # ------------------------------------------------------------------ grid management

    def _allocate(self, dims):
        n = int(np.prod([int(d) for d in dims], dtype=np.int64))
        if n > MAX_GRID_NODES or n * self.model.n_instances >= 1 << 31:
            box = [round(float(d - 1) * self.dx, 3) for d in dims]
            raise GridTooLarge(
                f"grid too large: {'x'.join(str(int(d)) for d in dims)} = {n:,} nodes ({n * GRID_BYTES_PER_NODE / 1e9:.1f} GB) "
                f"for a {box[0]} x {box[1]} x {box[2]} m box at dx {self.dx:g} m, over the limit of {MAX_GRID_NODES:,} "
                f"nodes; use a larger dx (production: the garment's extent / 100)")
        self.dims = tuple(int(d) for d in dims)
        self.n_nodes = n
        total = n * self.model.n_instances
        dev = self.device
        # float4 accumulators (xyz, w) so that a particle adds to a node in one atomic (kernels.py)
        self.grid_mv = wp.zeros(total, dtype=wp.vec4, device=dev)  # momentum, mass
        self.grid_v = wp.zeros(total, dtype=wp.vec4, device=dev)  # xyz, w unused: one 16-byte load a node (kernels.load_xyz)
        self.col_vw = wp.zeros(total, dtype=wp.vec4, device=dev)  # collider: sum w v, sum w
        self.col_n = wp.zeros(total, dtype=wp.vec4, device=dev)  # collider: sum w n, unused
        self.att_vw = wp.zeros(total, dtype=wp.vec4, device=dev)  # attachment: sum w m v, sum w m
        # node blocks P2G touched (grid.update_nodes visits only those); two arrays, swapped each
        # substep, so that the node pass clears the previous substep's flags, not the ones it reads
        self.block_dims = tuple(-(-d // gr.BLOCK) for d in self.dims)
        self.n_blocks = self.block_dims[0] * self.block_dims[1] * self.block_dims[2] * self.model.n_instances
        listed = self.node_blocks and self.config.block_list
        # listed: one flag array (the node pass clears the flags of the blocks it lists) and two
        # lists with their counts, swapped each substep (the node pass zeroes the other count)
        self.block_flags = [wp.zeros(self.n_blocks if self.node_blocks else 0, dtype=int, device=dev) for _ in range(1 if listed else 2)]
        self.block_lists = [wp.zeros(self.n_blocks if listed else 0, dtype=int, device=dev) for _ in range(2)]
        self.block_bases = [wp.zeros(self.n_blocks if listed else 0, dtype=wp.vec4i, device=dev) for _ in range(2)]
        self.block_counts = [wp.zeros(1, dtype=int, device=dev) for _ in range(2)]
        self._flag_parity = 0
        self.grid_reallocations += 1
        self._accumulators_clean = True  # wp.zeros; kept true by update_nodes (see grid.py)
        self._graphs.clear()  # they hold the old grid's buffers

    def node_mass(self) -> np.ndarray:
        """(B*N,) host copy of the nodes' mass as the last P2G left it (tests, diagnostics)."""
        return self.grid_mv.numpy()[:, 3].copy()

    def node_momentum(self) -> np.ndarray:
        """(B*N, 3) host copy of the nodes' momentum as the last P2G left it."""
        return self.grid_mv.numpy()[:, :3].copy()

    def grid_bytes(self) -> int:
        return self.n_nodes * self.model.n_instances * GRID_BYTES_PER_NODE

    def particle_bytes(self) -> int:
        m = self.model
        return m.n_instances * (m.n_verts * (12 * 3 + 36 + 4) + m.n_tris * (12 * 4 + 36 + 4))

    def _measure_bounds(self, state: State):
        self.bounds_lo.fill_(1.0e30)
        self.bounds_hi.fill_(-1.0e30)
        # CUDA: 1024 threads an instance, each folding ~V/1024 vertices (coalesced), reduced a warp
        # at a time before the atomics (an H100 ran the 256-thread version without the warp
        # reduction at 20-24 us, on the critical path once a chunk); the CPU runs threads one by
        # one, so one thread an instance
        per_instance = BOUNDS_THREADS if self._cuda else 1
        wp.launch(k.particle_bounds, dim=self.model.n_instances * per_instance,
                  inputs=[state.x, self.model.n_verts, per_instance, int(self._cuda), self.bounds_lo, self.bounds_hi],
                  device=self.device, **({"block_dim": 256} if self._cuda else {}))

    def garment_bounds(self, state: State):
        """(lo, hi) host arrays (B, 3) of the garment's box."""
        self._measure_bounds(state)
        return self.bounds_lo.numpy().astype(np.float64), self.bounds_hi.numpy().astype(np.float64)

    def fit_grid(self, state: State, expected_growth: float = 0.0, host_x: np.ndarray | None = None):
        """Host check once per frame: grow the grid if the garment's box (+margin) no longer fits.

        expected_growth [m] pads for how far the garment may spread before the next check.
        host_x: (B, V, 3) the host's copy of state.x, when it has one (simulate_garment reads the
        garment every frame): the box then comes from it and the device is not waited for.
        """
        if self.config.dense_box is not None:
            return
        if host_x is not None and host_x.size:
            self._measure_bounds(state)  # for the re-centring below, on the device
            lo, hi = col.point_bounds(host_x)
        else:
            lo, hi = self.garment_bounds(state)
        need = self._needed_dims(lo, hi, expected_growth)
        if any(n > d for n, d in zip(need, self.dims)):
            grow = np.maximum(need, np.ceil(np.asarray(self.dims) * self.config.growth_factor).astype(int))
            if self.n_nodes == 0 and self.config.first_box_headroom > 1.0:
                need = np.ceil(need * self.config.first_box_headroom).astype(int)
                grow = need
            self._allocate(tuple(int(g) if d < n else int(d) for g, n, d in zip(grow, need, self.dims)))
        self.recenter(state, measure=False)

    def _needed_dims(self, lo: np.ndarray, hi: np.ndarray, expected_growth: float) -> np.ndarray:
        """Nodes per axis that garments within (lo, hi) (B, 3) need, margin and growth included."""
        extent = (hi - lo).max(axis=0)
        pad = 2 * (self.margin_cells + 2) + 2 * math.ceil(expected_growth / self.dx)
        return np.ceil(extent / self.dx).astype(int) + pad

    def fits(self, lo: np.ndarray, hi: np.ndarray, expected_growth: float) -> bool:
        """Whether fit_grid would keep the grid as it is for garments within (lo, hi) (B, 3)."""
        if self.config.dense_box is not None:
            return True
        return self.n_nodes > 0 and all(n <= d for n, d in zip(self._needed_dims(lo, hi, expected_growth), self.dims))

    def grow_grid(self, state: State):
        """Every axis growth_factor larger (at least two cells), then re-centred on the garment."""
        if self.config.dense_box is not None:
            return
        d = np.asarray(self.dims)
        self._allocate(tuple(int(x) for x in np.maximum(np.ceil(d * self.config.growth_factor), d + 2)))
        self.recenter(state)

    def restart_from(self, state: State):
        """The caller put other values into `state` (a frame run again): forget the element
        forces kept for it (fused_stress) and any half-done substep's accumulators."""
        self._stress_of = None
        self._accumulators_clean = False
        self._ensure_clean()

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
        """Largest dt resolving the elastic waves: elastic_cfl * min(dx, edge) / c_max (default).

        elastic_length = "split" is the experiment elastic_cfl * min(edge / c_membrane, dx /
        c_normal) (membrane stress is Lagrangian, so the edge would be its length scale). It is
        NOT safe: on the demo skirt (edge 2.25 dx) it took 71 substeps at 0.5 and 36 at 1.0, and
        the latter tore (stretch 2.5x, speed clamps); the grid transfer does bind in-plane waves
        at dx. Measured onsets are in docs/solver.md ("Substeps"); kept for that record only.
        """
        m = self.model
        if self.config.elastic_length == "min":
            h = min(self.dx, m.edge_scale)
            return self.config.elastic_cfl * h / max(m.wave_speed(), 1e-12)
        membrane = m.edge_scale / max(m.membrane_wave_speed(), 1e-12)
        normal = self.dx / max(m.normal_wave_speed(), 1e-12)
        return self.config.elastic_cfl * min(membrane, normal)

    def max_dt(self, max_speed: float) -> float:
        """CFL: no particle or body point crosses more than cfl*dx in one substep."""
        v_dt = self.config.cfl * self.dx / max(max_speed, 1e-12)
        return min(v_dt, self.elastic_dt())

    # ------------------------------------------------------------------ the step

    def _ensure_clean(self):
        # The node accumulators (and block flags, lists' counts) are zeroed by the previous
        # substep's update_nodes (fused); a full clearing pass runs only when a P2G was not
        # followed by a grid update.
        if not self._accumulators_clean:
            wp.launch(
                gr.clear_grid,
                dim=len(self.grid_mv),
                inputs=[self.grid_mv, self.col_vw, self.col_n, self.att_vw],
                device=self.device,
            )
            for a in (*self.block_flags, *self.block_counts):
                a.zero_()
            self._accumulators_clean = True

    def _clear(self):
        self._ensure_clean()
        self._accumulators_clean = False

    def transfer_p2g(self, state: State, dt: float):
        """Element stress (unless the previous substep's element update left it for this state:
        SolverConfig.fused_stress), then one P2G of the vertices (momentum + in-plane impulse)
        and the element particles (normal stress, momentum)."""
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        self._clear()
        carry = int(self.config.element_momentum)
        if not (self.config.fused_stress and self._stress_of is state):
            self.vertex_force.zero_()
            if m.n_tris:
                self._launch_element_stress(state, carry)
        self._stress_of = None  # consumed by this P2G; the element update refills it (fused_stress)
        n_vertex_slots = m.n_instances * m.n_verts
        inputs = [state.x, state.v, state.affine, m.vertex_mass, self.vertex_force, state.elem_x, state.elem_v, m.elem_mass,
                  self.elem_grad, state.d3, self.normal_stress, carry, self.origin, dims, wp.vec3i(*self.block_dims), self.dx, dt,
                  m.n_verts, max(m.n_tris, 1), n_vertex_slots]
        wp.launch(et.p2g_particles, dim=(n_vertex_slots + m.n_instances * m.n_tris) * self.lanes, inputs=[*inputs, self.lanes],
                  outputs=[self.grid_mv, *self._p2g_blocks()], device=dev)

    def _p2g_blocks(self):
        """(flags, list, list's block bases, count) that this substep's P2G marks."""
        p = self._flag_parity
        return self.block_flags[p % len(self.block_flags)], self.block_lists[p], self.block_bases[p], self.block_counts[p]

    def _launch_element_stress(self, state: State, carry: int):
        m = self.model
        wp.launch(
            k.element_stress,
            dim=m.n_instances * m.n_tris,
            inputs=[state.x, m.faces, state.d3, m.rest_inv, m.elem_volume, m.mu, m.lam, m.gamma, m.kappa, m.isotropic, m.n_verts, m.n_tris,
                    state.v, carry],
            outputs=[self.vertex_force, self.normal_stress, self.elem_grad],
            device=self.device,
            **self._particle_launch,
        )

    def grid_update(self, state: State, control: Control | None, dt: float, gravity=None):
        """Grid velocity, body collider projection, attachment override (one fused node pass),
        and the control's body moved by dt.

        The splats (body samples, attached vertices) run first; `grid.update_nodes` then does
        v = p/m + dt g, the collider projection and the attachment override per node, zeroes
        the node accumulators for the next substep and advances the body (x += dt v).
        """
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        g = wp.vec3(*(m.gravity if gravity is None else gravity))
        if control is not None:
            self.splat_body(state, control)
        body_x = control.body_x if control is not None else self._no_body_x
        body_v = control.body_v if control is not None else self._no_body_x
        p = self._flag_parity
        flags, block_list, block_base, count = self._p2g_blocks()
        listed = len(block_list) > 0
        stale = self.block_flags[(1 - p) % len(self.block_flags)]
        if listed:
            mode, threads = 2, min(self.n_blocks, self.config.listed_blocks_in_flight) * gr.BLOCK ** 3
        elif self.node_blocks:
            mode, threads = 1, self.n_blocks * gr.BLOCK ** 3
        else:
            mode, threads = 0, len(self.grid_mv)
        dim = max(threads, len(body_x))
        wp.launch(
            gr.update_nodes,
            dim=dim,
            inputs=[self.grid_mv, self.col_vw, self.col_n, self.att_vw, m.body_friction, g, dt, self.config.damping,
                    self.config.attachment_override_share, dims, wp.vec3i(*self.block_dims), self.n_blocks,
                    mode, flags, block_list, block_base, count, dim, body_v],
            outputs=[self.grid_v, body_x, stale, self.block_counts[1 - p]],
            device=dev,
        )
        self._flag_parity = 1 - self._flag_parity
        self._accumulators_clean = True

    def splat_body(self, state: State, control: Control):
        """The body's splats onto the grid after P2G: collider samples (weighted body velocity and
        normal, on nodes that hold garment mass) and attached vertices (mass-weighted body
        velocity). Merged samples and attachments share one launch."""
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        has_samples = bool(control.n_samples or (self._cuda and control.sample_capacity))
        width = self._merged_width(control)  # 0 unless the samples are merged
        merged = width > 0
        if has_samples and not merged:
            wp.launch(
                col.splat_body_samples,
                dim=m.n_instances * control.n_samples,
                inputs=[control.sample_face, control.sample_bary, m.body_faces, control.body_x, control.body_v, self.origin, dims, self.dx,
                        control.n_samples, self.grid_mv],
                outputs=[self.col_vw, self.col_n],
                device=dev,
            )
        # CUDA: merged samples launch over the whole set (count on the device), so a captured graph
        # survives the per-frame change of active samples; CPU: only the active ones
        n_sample_slots = m.n_instances * width
        slots = n_sample_slots + m.n_instances * m.n_att
        if slots == 0:
            return
        none_i = self._no_index
        prepared = merged and (self.config.prepared_samples or self.config.overlap_prepare)
        if prepared:
            if self._prepare_pending:  # prepared on the second stream (prepare_next_splat)
                wp.get_stream(dev).wait_stream(self._prepare_stream)
                self._prepare_pending = False
            else:
                self._launch_prepare(control, width)
        sample_p, sample_vk, sample_n = self._sample_values if prepared else (self._no_body_x, self._no_vec4, self._no_body_x)
        wp.launch(
            col.splat_body,
            dim=slots * self.splat_lanes,
            inputs=[control.sample_face if merged else none_i, control.sample_bary if merged else self._no_body_x,
                    control.group_start if merged else none_i, control.group_faces if merged else none_i,
                    control.active if merged else none_i, control.n_active if merged else none_i,
                    m.body_faces, control.body_x, control.body_v, self.origin, dims, self.dx, max(width, 1), n_sample_slots,
                    state.x, m.vertex_mass, m.att_vertex, m.att_tri, m.att_bary, m.n_verts, max(m.n_att, 1), self.splat_lanes, int(prepared),
                    sample_p, sample_vk, sample_n, self.grid_mv],
            outputs=[self.col_vw, self.col_n, self.att_vw],
            device=dev,
        )

    def _merged_width(self, control: Control) -> int:
        """Merged sample slots an instance that the splat launches over (0: no merged samples)."""
        if control.group_start is None or not (control.n_samples or (self._cuda and control.sample_capacity)):
            return 0
        return control.sample_capacity if (self._cuda and control.sample_capacity) else control.n_samples

    def _ensure_sample_values(self, width: int):
        if self._sample_values is None or len(self._sample_values[0]) != width:
            dev = self.device
            self._sample_values = (wp.zeros(width, dtype=wp.vec3, device=dev), wp.zeros(width, dtype=wp.vec4, device=dev),
                                   wp.zeros(width, dtype=wp.vec3, device=dev))

    def _launch_prepare(self, control: Control, width: int, stream=None):
        self._ensure_sample_values(width)
        wp.launch(
            col.prepare_samples,
            dim=width,
            inputs=[control.sample_face, control.sample_bary, control.group_start, control.group_faces, control.active,
                    control.n_active, self.model.body_faces, control.body_x, control.body_v],
            outputs=list(self._sample_values),
            device=self.device,
            stream=stream,
            **self._particle_launch,
        )

    def prepare_next_splat(self, control: Control | None):
        """overlap_prepare: prepare the next splat's samples on the second stream, after everything
        issued so far on this one (the node pass that moved the body to where that splat reads it).
        The next splat_body waits for it; the work in between runs beside it."""
        if self._prepare_stream is None or control is None:
            return
        width = self._merged_width(control)
        if width == 0:
            return
        self._prepare_stream.wait_stream(wp.get_stream(self.device))
        self._launch_prepare(control, width, stream=self._prepare_stream)
        self._prepare_pending = True

    def transfer_g2p(self, state_in: State, state_out: State, control: Control | None, dt: float):
        m, dev = self.model, self.device
        dims = wp.vec3i(*self.dims)
        v_max = self.dx / max(dt, 1e-30)  # beyond this a particle leaves its B-spline support
        follow = bool(m.n_att and control is not None)
        body_x = control.body_x if follow else self._no_body_x
        body_v = control.body_v if follow else self._no_body_x
        fused = bool(self.config.fused_stress)
        lanes = self.gather_block
        prefetch = int(self.config.gather_prefetch)
        # lanes = 32: a particle's 32 consecutive threads are one hardware warp in any block of a
        # multiple of 32 threads; 128 rather than 32, which would cap a multiprocessor at half
        # its threads (32 blocks at most)
        block = {"block_dim": 128} if lanes > 1 else self._particle_launch
        wp.launch(
            k.g2p_vertices,
            dim=(m.n_instances * m.n_verts, lanes),
            inputs=[state_in.x, state_in.v, self.grid_v, self.origin, dims, self.dx, dt, v_max, m.n_verts,
                    int(follow), m.vertex_att, m.att_tri, m.att_bary, m.att_offset, m.body_faces, body_x, body_v, lanes, prefetch,
                    int(fused)],
            outputs=[state_out.x, state_out.v, state_out.affine, self.fault, self.vertex_force],
            device=dev,
            **block,
        )
        if m.n_tris:
            wp.launch(
                k.update_elements,
                dim=(m.n_instances * m.n_tris, lanes),
                inputs=[
                    state_out.x, state_out.v, m.faces, state_in.elem_x, state_in.d3, m.rest_inv, m.gamma, m.kappa, m.friction, m.isotropic,
                    self.grid_v, self.origin, dims, self.dx, dt, m.n_verts, m.n_tris, lanes, prefetch, m.elem_volume, m.mu, m.lam,
                    int(self.config.element_momentum), int(fused),
                ],
                outputs=[state_out.elem_x, state_out.elem_v, state_out.d3, self.vertex_force, self.normal_stress, self.elem_grad],
                device=dev,
                **block,
            )
        self._stress_of = state_out if fused else None

    def step(self, state_in: State, state_out: State, control: Control | None, dt: float, prepare_next: bool = False):
        """One substep: state_in -> state_out, and the control's body from t to t + dt (its
        positions move by dt * body_v). The grid must have been placed (fit_grid). With
        config.fused_stress the element forces of state_out are computed here too and reused by
        the next step if it starts from state_out: a caller that edits a State's arrays in place
        between steps must set solver._stress_of = None. prepare_next (run_substeps, inside a
        captured chunk): start the next substep's sample preparation beside this one's G2P."""
        if self.n_nodes == 0:
            self.fit_grid(state_in)
        elif self.substeps_since_recenter >= self.recenter_every:
            self.recenter(state_in)
        self.transfer_p2g(state_in, dt)
        self.grid_update(state_in, control, dt)
        if prepare_next:
            self.prepare_next_splat(control)
        self.transfer_g2p(state_in, state_out, control, dt)
        self.substeps_since_recenter += 1

    def chunk_substeps(self) -> int:
        """Substeps per run_substeps call that simulate_garment uses: one re-centring period."""
        return max(1, self.recenter_every)

    def run_substeps(self, s0: State, s1: State, control: Control | None, dt: float, k: int):
        """k substeps, ping-ponging s0 -> s1 -> s0 ...; after an odd k the
        result is in s1. Device only: no host read inside. On CUDA (config.cuda_graphs) the k
        substeps are captured once into a CUDA graph (starting with a re-centring, so every replay
        is the same launch sequence) and replayed while dt, k, the buffers and the grid are unchanged.
        """
        if self.n_nodes == 0:
            self.fit_grid(s0)
        if not (self._cuda and self.config.cuda_graphs):
            a, b = s0, s1
            for _ in range(k):
                self.step(a, b, control, dt)
                a, b = b, a
            return
        # a replayed graph always starts with a re-centring (harmless right after fit_grid)
        self.substeps_since_recenter = self.recenter_every if self.config.dense_box is None else 0
        # A graph replays the launches its capture saw, so the key holds everything on the host
        # side that chose them: the flag/list parity the chunk starts with (an odd k ends on the
        # other one), whether its first substep may reuse the element forces (fused_stress), and
        # the buffers; a graph starts from clean accumulators (a lone P2G is cleared here first).
        self._ensure_clean()
        p0 = self._flag_parity
        reuse_stress = bool(self.config.fused_stress and self._stress_of is s0)
        key = (float(dt), int(k), self.dims, self.grid_mv.ptr, s0.x.ptr, s1.x.ptr, p0, reuse_stress,
               None if control is None else (control.body_x.ptr, control.sample_face.ptr,
                                             control.sample_capacity or control.n_samples,
                                             None if control.group_start is None else control.group_start.ptr))
        overlap = k > 0 and self._prepare_stream is not None and control is not None and self._merged_width(control) > 0
        if overlap:  # allocated outside the capture
            self._ensure_sample_values(self._merged_width(control))
            key = (*key, *(a.ptr for a in self._sample_values))
        graph = self._graphs.get(key)
        if graph is None:
            try:
                with wp.ScopedCapture(device=self.device) as cap:
                    a, b = s0, s1
                    if overlap:
                        self.prepare_next_splat(control)  # the first splat's, beside the re-centring and P2G
                    for i in range(k):
                        self.step(a, b, control, dt, prepare_next=overlap and i + 1 < k)
                        a, b = b, a
            finally:
                self._prepare_pending = False  # a capture that failed half-way leaves nothing in flight
            graph = cap.graph
            if self._chain_keys is not None:
                self.chained_edges += link_kernel_chain(graph, self._chain_keys)
            if len(self._graphs) >= MAX_CACHED_GRAPHS:  # an odd k alternates two keys (parity, buffers)
                self._graphs.pop(next(iter(self._graphs)))
            self._graphs[key] = graph
            self.graph_captures += 1
        wp.capture_launch(graph)
        self.graph_launches += 1
        self.substeps_since_recenter = k
        # the host side as the chunk's last substep leaves it (a replay does not run step())
        self._flag_parity = (p0 + k) % 2
        self._stress_of = (s1 if k % 2 else s0) if self.config.fused_stress else None
        self._accumulators_clean = True

    def read_faults(self, reset: bool = True) -> np.ndarray:
        f = self.fault.numpy().copy()
        if reset:
            self.fault.zero_()
        return f
