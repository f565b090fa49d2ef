import sys
from pathlib import Path

import numpy as np
import pytest
import warp as wp

wp.config.quiet = True
sys.path.insert(0, str(Path(__file__).parent))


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


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
