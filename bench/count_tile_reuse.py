"""How much a warp reduction or a shared-memory tile would merge P2G's grid atomics on the bench
dress (bench/GPU_NOTES.md, round 2026-12-16 third session). Numpy only; no simulation.

    python bench/count_tile_reuse.py

Prints, for the dress's vertex + element particles at the reference dx (extent / 100):
same-base lanes per warp (what a warp-level reduction of equal stencil bases merges), writes per
distinct node in runs of 32/64/128 particles (what a per-block shared accumulator could merge),
and the atomics a fixed TILE^3 tile around a block's middle particle saves, in mesh order and in
a Morton order of the rest pose, also after shifting the garment (the order is fixed, the cloth
moves). Then the same writes-per-node count for the merged body collider samples near the
garment (within 2.5 dx of a particle; only nodes in the garment's stencils are written). Last,
for SolverConfig.morton_particles: the distinct 32-byte sectors of the grid velocity (12 bytes
a node) that a warp of 32 gathers reads, vertices and elements (and of the element update's
three vertex reads), in mesh order and after simulate.morton_renumbering, on a box of the
garment plus 8 cells a side."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_gpu import load  # noqa: E402
from solver.mpm.kernels import morton_codes  # noqa: E402

OFFSETS = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3)])


def bases(points, dx):
    return np.floor(points / dx - 0.5).astype(np.int64)


def keys(cells):
    c = cells - cells.min(axis=0) + 4
    return (c[:, 0] * 4096 + c[:, 1]) * 4096 + c[:, 2]


def same_base_per_warp(b):
    k = keys(b)
    return len(k) / sum(len(np.unique(k[i:i + 32])) for i in range(0, len(k), 32))


def writes_per_node(b, run):
    total = 0
    for i in range(0, len(b), run):
        total += len(np.unique(keys((b[i:i + run, None, :] + OFFSETS[None]).reshape(-1, 3))))
    return len(b) * 27 / total


def tile_cut(b, run, tile, reach):
    """Grid atomics without a tile / with one (touched tile nodes + adds outside the tile)."""
    atomics = 0
    for i in range(0, len(b), run):
        block = b[i:i + run]
        lo = block[min(run // 2, len(block) - 1)] - reach
        nodes = (block[:, None, :] + OFFSETS[None]).reshape(-1, 3)
        inside = np.all((nodes >= lo) & (nodes < lo + tile), axis=1)
        atomics += int((~inside).sum()) + len(np.unique(keys(nodes[inside])))
    return len(b) * 27 / atomics


def main():
    dress = load("dress")
    v, f = dress["vertices"], dress["faces"]
    dx = float((v.max(0) - v.min(0)).max()) / 100
    points = np.concatenate([v, v[f].mean(axis=1)])
    morton = np.argsort(morton_codes(points, dx), kind="stable")
    shift = np.array([0.37, -0.61, 0.23]) * dx
    print(f"dress: {len(points)} particles, dx {dx * 100:.3f} cm, median edge "
          f"{np.median(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)) / dx:.2f} dx, "
          f"{len(points) / len(np.unique(keys(bases(points, dx)))):.2f} particles a distinct base")
    for name, order in (("mesh order", np.arange(len(points))), ("Morton order", morton)):
        b, bs = bases(points[order], dx), bases(points[order] + shift, dx)
        print(f"{name}: same-base lanes a warp {same_base_per_warp(b):.2f} (shifted {same_base_per_warp(bs):.2f}); "
              "writes a distinct node, runs of 32/64/128: "
              + " / ".join(f"{writes_per_node(b, r):.2f}" for r in (32, 64, 128)))
        for run, tile, reach in ((64, 10, 4), (64, 12, 5), (128, 10, 4)):
            print(f"  {tile}^3 tile, {run}-particle blocks: atomics / {tile_cut(b, run, tile, reach):.2f} "
                  f"(shifted / {tile_cut(bs, run, tile, reach):.2f})")
    body_samples(dress, points, dx)
    gather_sectors(v, f, dx)


def gather_sectors(v, f, dx):
    from solver.mpm.simulate import morton_renumbering

    lo = v.min(axis=0) - 8 * dx
    dims = np.ceil((v.max(axis=0) + 8 * dx - lo) / dx).astype(np.int64) + 1

    def sectors_per_warp(p):
        nodes = bases(p - lo, dx)[:, None, :] + OFFSETS[None]
        sector = ((nodes[..., 0] * dims[1] + nodes[..., 1]) * dims[2] + nodes[..., 2]) * 12 // 32
        return np.mean([len(np.unique(sector[i:i + 32])) for i in range(0, len(p), 32)])

    def vertex_sectors_per_warp(faces):  # the element update reads its 3 vertices (12 bytes each)
        sector = faces * 12 // 32
        return np.mean([len(np.unique(sector[i:i + 32])) for i in range(0, len(faces), 32)])

    order, face_order, _, faces = morton_renumbering(v, f, dx)
    for name, (pv, fs) in (("mesh order", (v, f)), ("Morton renumbering", (v[order], faces))):
        print(f"gathers, {name}: 32-byte sectors a warp reads (of {27 * 32} node reads): vertices "
              f"{sectors_per_warp(pv):.0f}, elements {sectors_per_warp(pv[fs].mean(axis=1)):.0f}; "
              f"element vertex reads {vertex_sectors_per_warp(fs):.1f} sectors (of 96)")


def body_samples(dress, points, dx):
    import warp as wp
    from scipy.spatial import cKDTree

    from solver.mpm import collider

    wp.config.quiet = True
    samples = collider.BodySamples(dress["body_faces"], dress["body_frames"][:9], dx, "cpu", spacing=1.5)
    at = samples.positions(dress["body_frames"][0])
    near = at[cKDTree(points).query(at, distance_upper_bound=2.5 * dx)[0] < 2.5 * dx]
    massed = set(keys((bases(points, dx)[:, None, :] + OFFSETS[None]).reshape(-1, 3)).tolist())

    def massed_writes_per_node(b, run):
        writes = distinct = 0
        for i in range(0, len(b), run):
            k = keys((b[i:i + run, None, :] + OFFSETS[None]).reshape(-1, 3))
            k = k[np.isin(k, list(massed))]
            writes, distinct = writes + len(k), distinct + len(np.unique(k))
        return writes / max(distinct, 1)

    b = bases(near, dx)
    bm = b[np.argsort(morton_codes(near, dx), kind="stable")]
    print(f"collider samples: {samples.size} merged, {len(near)} within 2.5 dx of the garment; massed writes a distinct "
          f"node, runs of 32/64: merged order {massed_writes_per_node(b, 32):.2f} / {massed_writes_per_node(b, 64):.2f}, "
          f"Morton order {massed_writes_per_node(bm, 32):.2f} / {massed_writes_per_node(bm, 64):.2f}")


if __name__ == "__main__":
    main()
