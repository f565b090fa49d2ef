"""Is the grid fine enough for the garment's mesh? (dx against the edge lengths.)

The in-plane forces are Lagrangian (per vertex) but reach the cloth through the grid: when dx is
larger than the edges, a vertex and its neighbours share most of their B-spline stencil, their
equal and opposite edge forces cancel on the nodes, and the band of a spinning skirt tears (a
free vertex next to the attached waistband falls behind the body, its edge stretching linearly).
Measured on the demo skirt (median edge 2.9 cm, spin test clip, 40 frames at 25 fps, CPU): dx 4 cm
and 2.5 cm tear past 3x rest from frame ~17; dx 2 cm keeps every edge within 1.25x.
"""
from __future__ import annotations

import numpy as np

#: dx / median edge length above which the band was seen to tear (2.5 / 2.9); 2 / 2.9 was fine.
MAX_DX_OVER_EDGE = 0.75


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
    return (f"dx = {dx * 100:.2f} cm is coarse for this garment (median edge {edge * 100:.2f} cm): above "
            f"{MAX_DX_OVER_EDGE:.2f} x the edge length the grid cancels edge forces and attached bands "
            f"tear under fast motion; use dx <= {MAX_DX_OVER_EDGE * edge * 100:.2f} cm (see docs/solver.md)")
