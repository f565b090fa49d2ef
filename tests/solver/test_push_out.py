"""Vertices found inside a closed body are moved just outside it; others and kept ones stay."""
import numpy as np

from solver.mpm import push_out_of_body


def cube(half=0.5):
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def test_push_out_moves_inside_points_to_offset_outside():
    v, f = cube()
    pts = np.array([[0.0, 0.45, 0.0], [0.0, 0.8, 0.0], [0.3, 0.0, 0.0], [0.0, -0.4, 0.1]])
    out, moved = push_out_of_body(pts, v, f, offset=0.01, keep_ids=[3])
    assert moved == 2
    assert np.allclose(out[0], [0.0, 0.51, 0.0], atol=1e-5)     # nearest face is +Y
    assert np.allclose(out[1], pts[1]) and np.allclose(out[3], pts[3])  # outside / kept
    assert np.allclose(out[2], [0.51, 0.0, 0.0], atol=1e-5)


def test_start_push_out_relaxes_the_edges_it_tears():
    """A sheet started through a sphere: closest-point push-out alone sends neighbouring
    vertices to different sides (edges far beyond 1.5x rest); the solver's start-up push-out
    then shortens those edges and pushes out again: nothing inside, and the worst edge is
    shorter than the plain push-out left it."""
    import warp as wp

    from solver.mpm import GarmentMaterial, build_model, initial_state
    from solver.mpm.simulate import push_out
    from solver_scenes import icosphere, sheet

    bv, bf = icosphere(3, 0.1)
    sv, sf = sheet(13, 13, 0.3, 0.3, 0.0)
    sv = sv[:, [0, 2, 1]] + np.array([0.0, 0.0, 0.03])  # the sheet in the x-y plane, 3 cm above the centre
    edges = np.unique(np.sort(np.concatenate([sf[:, [0, 1]], sf[:, [1, 2]], sf[:, [2, 0]]]), 1), axis=0)
    rest = np.linalg.norm(sv[edges[:, 0]] - sv[edges[:, 1]], axis=1)
    plain, moved = push_out_of_body(sv, bv, bf, offset=0.01)
    plain_worst = float((np.linalg.norm(plain[edges[:, 0]] - plain[edges[:, 1]], axis=1) / rest).max())
    assert moved > 10 and plain_worst > 1.5  # the premise: the plain push-out tears edges

    model = build_model(sv, sf, [GarmentMaterial()], None, bf, device="cpu")
    state = initial_state(model, sv)
    push_out(model, state, bv, 0.01, "cpu")
    x = state.x.numpy().astype(np.float64)
    worst = float((np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1) / rest).max())
    again, still_inside = push_out_of_body(x, bv, bf, offset=0.01)
    assert still_inside == 0
    assert worst < plain_worst, (worst, plain_worst)
