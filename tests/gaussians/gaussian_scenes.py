"""Random Gaussian scenes shared by the rasterizer tests, in a module of their own: `from conftest
import` resolves to whichever conftest.py was imported first when several test folders run together."""


def random_scene(rng, n, sh_degree=3, depth=4.0, spread=1.0, log_scale=(-2.5, -1.2)):
    """Gaussians in front of a camera at the origin looking down +z."""
    means = rng.uniform(-spread, spread, (n, 3))
    means[:, 2] = depth + rng.uniform(-0.5 * spread, 0.5 * spread, n)
    return dict(
        means=means,
        quats=rng.normal(size=(n, 4)),
        log_scales=rng.uniform(*log_scale, (n, 3)),
        opacity_logits=rng.normal(0.5, 1.0, n),
        sh=rng.normal(size=(n, (sh_degree + 1) ** 2, 3)) * 0.4,
    )
