"""Same code path on CUDA (skipped where Warp sees no GPU; run it on the device machine)."""

import numpy as np
import pytest
import warp as wp

from solver.mpm import SolverConfig, simulate_garment
from solver_scenes import CLOTH, icosphere, sheet, static_frames

HAS_CUDA = wp.is_cuda_available()


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
def test_cuda_matches_cpu():
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = static_frames(sv, 6)
    mats = [CLOTH, CLOTH.replace(isotropic=True)]
    cfg = SolverConfig(margin_cells=4)
    cpu = simulate_garment(v, f, None, sf, frames, 25.0, mats, 0.025, 40, device="cpu", config=cfg)
    gpu = simulate_garment(v, f, None, sf, frames, 25.0, mats, 0.025, 40, device="cuda:0", config=cfg)
    assert gpu.success.all() and cpu.success.all()
    # GPU atomics sum in another order: agreement to float accumulation, not bitwise
    assert np.abs(gpu.positions - cpu.positions).max() < 1e-3
    # the per-frame checks (reduced on the device) agree too, frame by frame
    np.testing.assert_allclose(gpu.max_edge_stretch, cpu.max_edge_stretch, rtol=1e-3)
    np.testing.assert_allclose(gpu.max_depth, cpu.max_depth, atol=1e-3)
    assert np.ptp(cpu.max_edge_stretch) > 1e-4  # the frames differ, so a shift would show


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
@pytest.mark.parametrize("option", [dict(gather_block=32), dict(fused_stress=False), dict(stencil_lanes=8), dict(recenter_every=10),
                                    dict(prepared_samples=True, overlap_prepare=False), dict(overlap_prepare=False),
                                    dict(block_list=False), dict(node_blocks=False), dict(particle_block=256),
                                    dict(morton_particles=True), dict(check_every=50), dict(growth_factor=1.1),
                                    dict(first_box_headroom=1.0), dict(gather_prefetch=True),
                                    dict(chain_launches=False), dict(pipeline_frames=False),
                                    dict(chain_launches=False, pipeline_frames=False)])
def test_cuda_fast_paths_keep_the_motion(option):
    """The GPU-only and opt-in paths, and the CUDA defaults turned off (a warp a particle in the
    gathers, a separate element-stress launch, 8 threads a particle in P2G instead of 9, a
    re-centring every 10 substeps instead of 40,
    collider samples prepared in line or summed per lane instead of on a second stream,
    the node pass over every box node or every flagged block, Warp's default block size, the Morton renumbering, host grid checks inside a
    frame, the CPU's growth factor, a first box without headroom, the gathers' loads written
    first, graphs without programmatic edges, each frame queued only once the last one's result
    is taken) move the cloth as the CUDA
    defaults do, to float accumulation order."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = static_frames(sv, 5)
    base = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 40, device="cuda:0", config=SolverConfig(margin_cells=4))
    fast = simulate_garment(v, f, None, sf, frames, 25.0, CLOTH, 0.025, 40, device="cuda:0",
                            config=SolverConfig(margin_cells=4, **option))
    assert base.success.all() and fast.success.all()
    assert np.abs(base.positions[:, -1] - base.positions[:, 0]).max() > 0.01  # it moved
    assert np.abs(fast.positions - base.positions).max() < 1e-4


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
@pytest.mark.parametrize("option", [dict(), dict(block_list=False), dict(fused_stress=False), dict(overlap_prepare=False)])
def test_cuda_graphs_with_odd_chunks_replay_the_plain_launches(option):
    """A chunk of an odd number of substeps ends on the other flag/list parity (and, with
    fused_stress, the CUDA default, on the other state): replayed graphs must pick up where the last one left off,
    as plain launches do. The default graphs prepare the collider samples on a second stream
    (overlap_prepare), the plain launches in line."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    args = (v, f, None, sf, static_frames(sv, 4), 25.0, CLOTH, 0.025, 21)
    cfg = dict(margin_cells=4, recenter_every=3, **option)
    g = simulate_garment(*args, device="cuda:0", config=SolverConfig(**cfg))
    p = simulate_garment(*args, device="cuda:0", config=SolverConfig(cuda_graphs=False, **cfg))
    assert g.timing["graph_launches"] > 3 * g.timing["graph_captures"]  # replayed, not only captured
    assert g.success.all() and p.success.all()
    np.testing.assert_allclose(g.positions, p.positions, atol=1e-4)


@pytest.mark.skipif(not HAS_CUDA or wp.get_device("cuda:0").arch < 90, reason="no CUDA device of sm_90 or later")
def test_cuda_chained_graphs_wait_for_each_kernel():
    """With programmatic edges (chain_launches on sm_90) each substep kernel's blocks
    start while the kernel before it drains and must wait on the device for its results: a
    kernel that read its inputs early would move the cloth differently from plain launches, in
    which each kernel starts after the last one ended. A body rises into the sheet, so the
    grid, the collider and the attachment-free cloth all change every substep."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = np.stack([sv + np.array([0.0, 0.02 * i, 0.0]) for i in range(5)]).astype(np.float32)
    args = (v, f, None, sf, frames, 25.0, CLOTH, 0.025, 40)
    chained = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4))  # the CUDA default
    plain = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4, cuda_graphs=False))
    # every substep has at least its four dependent kernel boundaries made programmatic
    assert chained.timing["graph_chained_edges"] >= 4 * 40
    assert chained.success.all() and plain.success.all()
    assert np.abs(plain.positions[:, -1] - plain.positions[:, 0]).max() > 0.05  # it moved
    np.testing.assert_allclose(chained.positions, plain.positions, atol=1e-4)


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
def test_cuda_samples_prepared_beside_the_substeps_follow_a_moving_body():
    """overlap_prepare prepares each substep's collider samples on a second stream after the node
    pass that moved the body: with a body that moves (here a sphere rising into the sheet) a
    preparation that ran too early, or not at all, would splat the body where it was. The
    default graphs move the cloth as the samples prepared in line, and as plain launches do."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = np.stack([sv + np.array([0.0, 0.02 * i, 0.0]) for i in range(6)]).astype(np.float32)
    args = (v, f, None, sf, frames, 25.0, CLOTH, 0.025, 40)
    cfg = dict(margin_cells=4, recenter_every=5)
    runs = [simulate_garment(*args, device="cuda:0", config=SolverConfig(**cfg, **extra))
            for extra in (dict(), dict(overlap_prepare=False, prepared_samples=True), dict(cuda_graphs=False))]
    assert all(r.success.all() for r in runs)
    assert runs[0].timing["graph_captures"] > 0
    lift = runs[1].positions[:, -1, :, 1] - runs[1].positions[:, 0, :, 1]
    assert lift.min() > 0.05  # the sphere (0.5 mm a substep) carried the sheet up
    for r in runs[1:]:
        np.testing.assert_allclose(runs[0].positions, r.positions, atol=1e-4)


@pytest.mark.skipif(not HAS_CUDA, reason="no CUDA device")
def test_cuda_pipelined_frames_follow_a_moving_body():
    """pipeline_frames on the device: each frame's set-up (grid fit, body inputs, sample
    selection) and substeps are queued before the host has the last frame's result; they must
    run on that result, not on the buffers as they were when queued. A sphere rises and slides
    into the sheet, so each frame's collider inputs differ."""
    sv, sf = icosphere(2, 0.08)
    v, f = sheet(9, 9, 0.2, 0.2, 0.1)
    frames = np.stack([sv + np.array([0.01 * i, 0.02 * i, 0.0]) for i in range(8)])
    args = (v, f, None, sf, frames, 25.0, CLOTH, 0.025, 40)
    piped = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4))  # the CUDA default
    plain = simulate_garment(*args, device="cuda:0", config=SolverConfig(margin_cells=4, pipeline_frames=False))
    assert piped.timing["frames_ahead"] >= 3
    assert piped.success.all() and plain.success.all()
    assert np.abs(plain.positions[:, -1] - plain.positions[:, 0]).max() > 0.05  # it moved
    np.testing.assert_allclose(piped.positions, plain.positions, atol=1e-4)
    np.testing.assert_allclose(piped.max_depth, plain.max_depth, atol=1e-4)
