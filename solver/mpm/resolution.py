"""Is the grid finer than the garment's mesh? (dx against the median edge length.)

Cloth detail shorter than dx (folds, the band's neighbourhood) reaches the grid only through
the B-spline stencil, so a grid coarser than the mesh wastes the mesh's resolution. This module
only advises: `simulate` and `fit_physics` warn when dx exceeds the median edge length.

History (docs/solver.md): the first demo's spin tore the skirt's band at dx 4 cm (7.2x rest),
which first looked like a resolution limit (dx 2 cm did not tear). The cause was the grid-level
attachment override (solver.SolverConfig.attachment_override_share); after that fix dx 4 cm keeps
the same spin within 1.29x. No tear threshold in dx is claimed here.
"""
from __future__ import annotations

import numpy as np

#: dx / median edge length above which the stages warn (the grid is coarser than the mesh).
MAX_DX_OVER_EDGE = 1.0


def median_edge_length(vertices, faces) -> float:
    x = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if f.size == 0:
        return float("inf")
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    return float(np.median(np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1)))


def resolution_warning(vertices, faces, dx: float) -> str | None:
    """A message when dx is too coarse for this mesh (None when fine)."""
    edge = median_edge_length(vertices, faces)
    if dx <= MAX_DX_OVER_EDGE * edge:
        return None
    return (f"dx = {dx * 100:.2f} cm is coarser than this garment's mesh (median edge {edge * 100:.2f} cm): "
            f"detail below dx is not resolved; dx <= {MAX_DX_OVER_EDGE * edge * 100:.2f} cm uses the mesh's "
            f"resolution (see docs/solver.md)")
