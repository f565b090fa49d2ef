import numpy as np

from solver.gaussians.shadow import ShadowMLP, ambient_occlusion, apply_shading, apply_shading_backward


def test_ao_range_and_crease_vs_convex():
    # An L-shaped concave crease (floor + wall) and, far away, an isolated convex box top.
    floor = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1]], float)
    wall = np.array([[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]], float)
    box = np.array([[5, 0, 0], [6, 0, 0], [6, 0, 1], [5, 0, 1]], float)
    verts = np.concatenate([floor, wall, box])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    faces = np.concatenate([quad, quad + 4, quad + 8])
    points = np.array([[0.02, 0.0, 0.5], [0.5, 0.0, 0.5], [5.5, 0.0, 0.5]])
    normals = np.tile([0.0, 1.0, 0.0], (3, 1))
    ao = ambient_occlusion(verts, faces, points, normals, rays=64, max_distance=2.0)
    assert np.all((ao >= 0) & (ao <= 1))
    assert ao[0] < ao[1] < ao[2] + 1e-9, ao
    assert ao[2] == 1.0
    assert ao[0] < 0.75
    # Facing the wall from 5 cm: only grazing rays escape past its edges.
    inside = ambient_occlusion(verts, faces, [[0.05, 0.5, 0.5]], [[-1.0, 0.0, 0.0]], rays=64, max_distance=2.0)
    assert inside[0] < 0.05


def test_ao_of_the_scene(tiny_data):
    from solver.gaussians.shadow import face_features

    f = face_features(tiny_data.vertices[0], tiny_data.faces, tiny_data.carrying()[:200], rays=8)
    assert f.shape == (200, 3)
    assert np.all((f[:, :2] >= 0) & (f[:, :2] <= 1))


def test_mlp_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    mlp = ShadowMLP(3, 8, seed=1)
    for k in mlp.params:  # leave the zero initialisation so every path carries gradient
        mlp.params[k] = mlp.params[k] + rng.normal(0, 0.5, mlp.params[k].shape)
    x = rng.random((13, 3))
    w = rng.normal(size=13)
    s = mlp.forward(x)
    assert np.all((s > 0) & (s < 2))
    grads = mlp.backward(w)
    eps = 1e-6
    for k, p in mlp.params.items():
        num = np.zeros_like(p)
        for idx in np.ndindex(p.shape):
            old = p[idx]
            p[idx] = old + eps
            fp = w @ mlp.forward(x)
            p[idx] = old - eps
            fm = w @ mlp.forward(x)
            p[idx] = old
            num[idx] = (fp - fm) / (2 * eps)
        np.testing.assert_allclose(grads[k], num, rtol=1e-6, atol=1e-8)


def test_mlp_starts_at_one():
    s = ShadowMLP(seed=0).forward(np.random.default_rng(0).random((5, 3)))
    np.testing.assert_array_equal(s, 1.0)


def test_shading_scales_colour_and_its_gradient():
    from solver.gaussians.params import SH_C0

    rng = np.random.default_rng(2)
    sh = rng.normal(size=(4, 4, 3))
    s = rng.uniform(0.2, 1.8, 4)
    out = apply_shading(sh, s)
    # Colour of the DC + band 1 at a direction: SH(d)+0.5 scales by s.
    basis = np.array([SH_C0, -0.4886 * 0.3, 0.4886 * 0.5, -0.4886 * 0.2])
    np.testing.assert_allclose(np.einsum("k,nkc->nc", basis, out) + 0.5,
                               s[:, None] * (np.einsum("k,nkc->nc", basis, sh) + 0.5), rtol=1e-12)
    d_out = rng.normal(size=sh.shape)
    d_sh, d_s = apply_shading_backward(sh, s, d_out)
    eps = 1e-6
    num_s = np.array([(np.sum(d_out * apply_shading(sh, s + eps * np.eye(4)[i])) -
                       np.sum(d_out * apply_shading(sh, s - eps * np.eye(4)[i]))) / (2 * eps) for i in range(4)])
    np.testing.assert_allclose(d_s, num_s, rtol=1e-6)
    np.testing.assert_allclose(d_sh, d_out * s[:, None, None])
