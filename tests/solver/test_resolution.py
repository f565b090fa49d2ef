import numpy as np

from solver.mpm.resolution import MAX_DX_OVER_EDGE, median_edge_length, resolution_warning


def _grid(n, h):
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    v = np.concatenate([ij * h, np.zeros((len(ij), 1))], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def test_median_edge_of_a_regular_grid():
    v, f = _grid(6, 0.02)
    # edges: 2 * 5 * 6 axis-aligned (0.02) and 25 diagonals (0.0283): the median is 0.02
    assert abs(median_edge_length(v, f) - 0.02) < 1e-12


def test_warning_threshold_follows_the_edge_length():
    v, f = _grid(6, 0.02)
    assert resolution_warning(v, f, MAX_DX_OVER_EDGE * 0.02 * 0.99) is None
    msg = resolution_warning(v, f, 0.04)
    assert msg is not None and "median edge 2.00 cm" in msg
