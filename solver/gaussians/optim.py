"""Adam over Warp arrays (any shape; updated in place on their device)."""

from __future__ import annotations

import warp as wp

# Hand-written or no backward here: skip generating Warp adjoints (faster builds).
wp.set_module_options({"enable_backward": False})


@wp.kernel
def adam_step(
    params: wp.array(dtype=float),
    grads: wp.array(dtype=float),
    m: wp.array(dtype=float),
    v: wp.array(dtype=float),
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
    bias1: float,
    bias2: float,
):
    i = wp.tid()
    g = grads[i]
    m[i] = beta1 * m[i] + (1.0 - beta1) * g
    v[i] = beta2 * v[i] + (1.0 - beta2) * g * g
    params[i] = params[i] - lr * (m[i] / bias1) / (wp.sqrt(v[i] / bias2) + eps)


class Adam:
    """Adam (Kingma & Ba) with one learning rate per named parameter array.

    ``params`` maps names to contiguous float32 Warp arrays; ``step(grads)`` takes a mapping
    with the same names (missing names are skipped, e.g. frozen parameters).
    """

    def __init__(self, params: dict, lr, betas=(0.9, 0.999), eps: float = 1e-15):
        self.params = dict(params)
        self.lr = dict(lr) if isinstance(lr, dict) else {name: float(lr) for name in self.params}
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.t = 0
        self.m = {k: wp.zeros_like(a) for k, a in self.params.items()}
        self.v = {k: wp.zeros_like(a) for k, a in self.params.items()}

    def step(self, grads: dict) -> None:
        self.t += 1
        bias1 = 1.0 - self.beta1**self.t
        bias2 = 1.0 - self.beta2**self.t
        for name, p in self.params.items():
            g = grads.get(name)
            if g is None or p.size == 0:
                continue
            if g.shape != p.shape:
                raise ValueError(f"gradient for {name!r} has shape {g.shape}, parameter {p.shape}")
            wp.launch(
                adam_step, p.size,
                inputs=[p.flatten(), g.flatten(), self.m[name].flatten(), self.v[name].flatten(),
                        float(self.lr.get(name, 0.0)), self.beta1, self.beta2, self.eps, bias1, bias2],
                device=p.device,
            )
