import numpy as np

from solver.gaussians.train import TrainConfig, densify_and_prune, fit_appearance


def small_cfg(**kw):
    base = dict(iterations=40, densify_every=10, densify_start=0.2, densify_stop=0.8, ao_rays=8, init_colors=False, seed=3)
    base.update(kw)
    return TrainConfig(**base)


def test_training_reduces_loss_and_is_deterministic(tiny_data):
    cfg = small_cfg()
    m1, h1 = fit_appearance(tiny_data, cfg)
    first, last = np.mean(h1["loss"][:5]), np.mean(h1["loss"][-5:])
    assert last < 0.6 * first, (first, last)
    assert np.nanmean(h1["psnr"][-5:]) > np.nanmean(h1["psnr"][:5]) + 3.0
    # Densification ran and every carrying face still has a Gaussian.
    assert max(h1["gaussians"]) > h1["gaussians"][0]
    assert set(np.unique(m1.params["face_ids"])) == set(tiny_data.carrying())
    m2, h2 = fit_appearance(tiny_data, cfg)
    assert h1["loss"] == h2["loss"]
    for k, v in m1.params.items():
        np.testing.assert_array_equal(v, m2.params[k])
    for k, v in m1.shadow.params.items():
        np.testing.assert_array_equal(v, m2.shadow.params[k])
    np.testing.assert_array_equal(m1.color_matrix, m2.color_matrix)
    # Camera 0 is the colour reference; camera 1 learned something.
    np.testing.assert_array_equal(m1.color_matrix[0], np.eye(3))
    assert not np.allclose(m1.color_matrix[1], np.eye(3))
    # A different seed gives a different run.
    _, h3 = fit_appearance(tiny_data, small_cfg(seed=4, iterations=5))
    assert h3["loss"] != h1["loss"][:5]


def test_shadow_off_and_model_round_trip(tiny_data):
    from solver.gaussians.train import AppearanceModel

    m, h = fit_appearance(tiny_data, small_cfg(iterations=6, shadow=False, color_correction="gain"))
    assert m.shadow is None
    assert np.all(m.shading(tiny_data.vertices[0], tiny_data.faces) == 1.0)
    off_diag = m.color_matrix[1][~np.eye(3, dtype=bool)]
    assert np.all(off_diag == 0.0)
    m2 = AppearanceModel.from_arrays(m.to_arrays())
    cam = tiny_data.cameras[1]
    a, _ = m.render(tiny_data.vertices[1], tiny_data.faces, cam, 1)
    b, _ = m2.render(tiny_data.vertices[1], tiny_data.faces, cam, 1)
    np.testing.assert_array_equal(a, b)


def test_densify_and_prune_keep_one_per_face():
    rng = np.random.default_rng(0)
    n, faces = 60, 20
    params = {
        "face_ids": np.repeat(np.arange(faces), 3).astype(np.int32),
        "offsets": rng.normal(size=(n, 3)).astype(np.float32),
        "log_scales": rng.normal(-1, 0.8, (n, 3)).astype(np.float32),
        "quats": rng.normal(size=(n, 4)).astype(np.float32),
        "opacity_logits": rng.normal(size=n).astype(np.float32),
        "sh": rng.normal(size=(n, 1, 3)).astype(np.float32),
    }
    # Faces 0..9: every Gaussian transparent (would be pruned); some large ones get split.
    params["opacity_logits"][:30] = -12.0
    cfg = TrainConfig(prune_opacity=0.01, densify_grad=1.0, split_scale=0.6)
    grad = rng.uniform(0, 2, n)
    new, src, is_new = densify_and_prune(params, grad, cfg, rng, max_count=200)
    assert set(np.unique(new["face_ids"])) == set(range(faces))
    assert len(src) == len(new["face_ids"]) and is_new.dtype == bool
    # Transparent Gaussians are gone except the rescued one per face (and densified copies).
    kept_old = src[~is_new]
    assert np.all((params["opacity_logits"][kept_old] > -12.0) | np.isin(params["face_ids"][kept_old], np.arange(10)))
    for f in range(10):
        assert ((new["face_ids"] == f) & ~is_new).sum() <= 1 or ((params["face_ids"][src] == f) & is_new).any()
    # Split children have smaller scales than their parents.
    big = np.exp(params["log_scales"].max(1)) > cfg.split_scale
    split_children = is_new & big[src]
    assert split_children.any()
    np.testing.assert_allclose(new["log_scales"][split_children], params["log_scales"][src[split_children]] - np.log(1.6), rtol=1e-6)
    # Every clone/split parent had a gradient above the threshold; the cap holds.
    assert np.all(grad[src[is_new]] > cfg.densify_grad)
    new2, _, _ = densify_and_prune(params, grad, cfg, rng, max_count=n + 3)
    assert len(new2["face_ids"]) <= n + 3 + 3  # splits replace their parent by two
