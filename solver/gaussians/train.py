"""Fitting mesh-bound Gaussians to multi-view images (issue 7 parts 3-4). Numerics only.

One :class:`BoundGaussians` set rides on a combined triangle mesh (e.g. body faces followed by
garment faces; ``TrainingData.gaussian_faces`` says which faces carry Gaussians, e.g. a subset
of the body's). Each iteration draws one (training frame, camera) pair from a seeded generator,
binds the Gaussians to that frame's mesh, optionally multiplies their colours by the
quasi-shadowing MLP's output for that frame's occlusion features, renders (background 0), applies
the camera's colour correction ``A_c·C + α·b_c`` (camera 0 is the reference, fixed to identity),
composites over a background (a random colour per iteration by default, so alpha is supervised
by the mask) and steps Adam on ``0.8·L1 + 0.2·(1 − SSIM)`` against the masked target composited
over the same background.

Densification (3DGS, in face-local units): every ``densify_every`` iterations inside the
densification window, Gaussians whose mean view-space gradient (pixel-mean gradient × half the
image size, i.e. NDC units as in 3DGS) exceeds ``densify_grad`` are cloned (small) or split in
two (largest local scale > ``split_scale`` face sizes, children sampled from the parent, scales
/1.6). Pruning removes Gaussians with opacity < ``prune_opacity`` but never the last Gaussian of
a face: the most opaque one of each face always stays.

Deterministic for a seed on CPU (Warp's CPU kernels run on one thread, so even the backward's
atomics add in a fixed order); on CUDA atomics make the last bits vary.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from .binding import BoundGaussians, bind_to_mesh, bind_to_mesh_backward
from .camera import Camera
from .losses import photometric_loss, psnr
from .optim import Adam
from .params import SH_C0
from .render import render, render_backward
from .shadow import NumpyAdam, ShadowMLP, apply_shading, apply_shading_backward, face_features

PARAM_NAMES = ("offsets", "log_scales", "quats", "opacity_logits", "sh")


@dataclass
class TrainConfig:
    iterations: int = 300
    sh_degree: int = 0
    sh_increase_every: int = 100        # grow the active SH degree by one every this many its
    shadow: bool = True
    seed: int = 0
    per_face: int = 1
    init_log_scale: float = math.log(0.5)   # local (face-size units), in-plane axes
    init_normal_log_scale: float = math.log(0.15)
    init_opacity: float = 0.9
    init_colors: bool = True            # start each face's colour from the images it projects to
    lr: dict = field(default_factory=lambda: {"offsets": 5e-3, "log_scales": 1e-2, "quats": 2e-3,
                                              "opacity_logits": 5e-2, "sh": 1.5e-2})
    lr_decay: dict = field(default_factory=lambda: {"offsets": 0.01, "shadow": 0.1, "color": 0.1})
    # final/initial learning-rate ratio, exponential over the run (3DGS decays positions 100x)
    lr_color: float = 1e-3
    lr_shadow: float = 3e-2
    shadow_hidden: int = 16
    color_correction: str = "affine"    # "affine" (3x3 + bias), "gain" (per channel gain + bias), "none"
    background: str = "random"          # "random" (per iteration), "black", "white"
    densify_start: float = 0.15         # fractions of ``iterations``
    densify_stop: float = 0.7
    densify_every: int = 50
    densify_grad: float = 2e-4
    split_scale: float = 0.6
    prune_opacity: float = 0.01
    max_gaussians: int | None = None    # default: 3x the initial count
    ao_rays: int = 32
    ao_distance: float = 0.3


@dataclass
class TrainingData:
    cameras: list            # list[Camera]
    images: np.ndarray       # (C, T, H, W, 3) uint8 (or float in [0,1])
    masks: np.ndarray | None  # (C, T, H, W) bool; None = every pixel is foreground
    vertices: np.ndarray     # (T, V, 3) the combined mesh of each training frame
    faces: np.ndarray        # (F, 3)
    gaussian_faces: np.ndarray | None = None  # faces carrying Gaussians (default: all)
    init_log_scale_offset: np.ndarray | None = None  # (len(gaussian_faces),) added to the init scale

    def carrying(self) -> np.ndarray:
        return np.arange(len(self.faces)) if self.gaussian_faces is None else np.asarray(self.gaussian_faces, np.int64)


@dataclass
class AppearanceModel:
    """Trained parameters: bound Gaussians (numpy, face ids into the combined mesh), the shadow
    MLP (or None), per-camera colour correction ``color_matrix`` (C,3,3), ``color_bias`` (C,3)."""

    params: dict
    shadow: ShadowMLP | None
    color_matrix: np.ndarray
    color_bias: np.ndarray
    ao_rays: int = 32
    ao_distance: float = 0.3

    @property
    def count(self) -> int:
        return len(self.params["face_ids"])

    def bound(self, device="cpu") -> BoundGaussians:
        return BoundGaussians.from_numpy(**{k: self.params[k] for k in ("face_ids",) + PARAM_NAMES}, device=device)

    def features(self, vertices, faces, device="cpu") -> np.ndarray:
        """(N, 3) occlusion features of every Gaussian for one posed mesh (per parent face)."""
        ids = self.params["face_ids"]
        unique, inverse = np.unique(ids, return_inverse=True)
        return face_features(vertices, faces, unique, self.ao_rays, self.ao_distance, device)[inverse]

    def shading(self, vertices, faces, device="cpu", shadow: bool = True) -> np.ndarray:
        if self.shadow is None or not shadow:
            return np.ones(self.count)
        return self.shadow.forward(self.features(vertices, faces, device))

    def gaussians(self, vertices, faces, device="cpu", shadow: bool = True, bound=None):
        bound = self.bound(device) if bound is None else bound
        g = bind_to_mesh(bound, vertices, faces)
        if self.shadow is not None and shadow:
            s = self.shading(vertices, faces, device)
            g.sh = wp.array(apply_shading(self.params["sh"], s).astype(np.float32), dtype=float, device=device)
        return g

    def render(self, vertices, faces, camera: Camera, camera_index: int | None = None, background=(0.0, 0.0, 0.0),
               device="cpu", shadow: bool = True, gaussians=None):
        """(rgb (H,W,3) float composited over ``background``, alpha (H,W)) of one posed mesh.
        ``camera_index`` picks a capture camera's colour correction (None: identity)."""
        g = self.gaussians(vertices, faces, device, shadow) if gaussians is None else gaussians
        r = render(g, camera, background=(0.0, 0.0, 0.0))
        A, b = (np.eye(3), np.zeros(3)) if camera_index is None else (self.color_matrix[camera_index], self.color_bias[camera_index])
        out, a = _correct(r.color_numpy(), r.alpha_numpy(), A, b, np.asarray(background, np.float64))
        return out, a

    def to_arrays(self) -> dict:
        out = {f"g_{k}": np.asarray(v) for k, v in self.params.items()}
        out.update(color_matrix=self.color_matrix, color_bias=self.color_bias,
                   ao_rays=np.int64(self.ao_rays), ao_distance=np.float64(self.ao_distance),
                   has_shadow=np.bool_(self.shadow is not None))
        if self.shadow is not None:
            out.update(self.shadow.state())
        return out

    @staticmethod
    def from_arrays(arrays, prefix: str = "") -> "AppearanceModel":
        a = {k[len(prefix):]: arrays[k] for k in arrays.keys() if k.startswith(prefix)}
        params = {k[2:]: np.asarray(v) for k, v in a.items() if k.startswith("g_")}
        shadow = ShadowMLP.from_state(a) if bool(a["has_shadow"]) else None
        return AppearanceModel(params, shadow, np.asarray(a["color_matrix"], np.float64), np.asarray(a["color_bias"], np.float64),
                               int(a["ao_rays"]), float(a["ao_distance"]))


def _correct(color, alpha, A, b, bg):
    a = alpha[..., None]
    return color @ A.T + a * b + (1.0 - a) * bg, alpha


def _quat_matrices(q):
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def densify_and_prune(params: dict, grad_avg: np.ndarray, cfg: TrainConfig, rng, max_count: int):
    """New parameter dict, the source index of every new row and whether it is a new Gaussian.

    Keeps at least one Gaussian on every face that had one (the most opaque one)."""
    n = len(params["face_ids"])
    cand = grad_avg > cfg.densify_grad
    room = max(0, max_count - n)
    if cand.sum() > room:
        order = np.argsort(-grad_avg, kind="stable")
        cand = np.zeros(n, bool)
        cand[order[:room]] = True
    big = np.exp(params["log_scales"].max(axis=1)) > cfg.split_scale
    split, clone = cand & big, cand & ~big
    # Pruning (before adding children; children of a kept parent are never pruned now).
    opacity = 1.0 / (1.0 + np.exp(-params["opacity_logits"]))
    keep = (opacity >= cfg.prune_opacity) & ~split
    faces = params["face_ids"]
    order = np.lexsort((-opacity, faces))
    first = order[np.r_[True, faces[order][1:] != faces[order][:-1]]]     # most opaque per face
    kept_faces = np.zeros(faces.max() + 1 if n else 0, bool)
    kept_faces[faces[keep]] = True
    kept_faces[faces[split]] = True            # a split parent leaves two children on its face
    rescue = first[~kept_faces[faces[first]]]
    keep[rescue] = True

    src = [np.nonzero(keep)[0], np.nonzero(clone)[0]]
    new_rows = [{k: params[k][keep] for k in params}, {k: params[k][clone] for k in params}]
    is_new = [np.zeros(keep.sum(), bool), np.ones(clone.sum(), bool)]
    sp = np.nonzero(split)[0]
    if len(sp):
        R = _quat_matrices(params["quats"][sp].astype(np.float64))
        sigma = np.exp(params["log_scales"][sp].astype(np.float64))
        for _ in range(2):
            z = rng.normal(size=(len(sp), 3)) * sigma
            child = {k: params[k][sp].copy() for k in params}
            child["offsets"] = (params["offsets"][sp] + np.einsum("nij,nj->ni", R, z)).astype(np.float32)
            child["log_scales"] = (params["log_scales"][sp] - np.log(1.6)).astype(np.float32)
            new_rows.append(child)
            src.append(sp)
            is_new.append(np.ones(len(sp), bool))
    out = {k: np.concatenate([r[k] for r in new_rows]) for k in params}
    return out, np.concatenate(src), np.concatenate(is_new)


def _initial_params(data: TrainingData, cfg: TrainConfig, images_f: callable) -> dict:
    carry = data.carrying()
    bound = BoundGaussians.on_faces(len(carry), per_face=cfg.per_face, sh_degree=cfg.sh_degree,
                                    opacity_logit=math.log(cfg.init_opacity / (1 - cfg.init_opacity)),
                                    seed=cfg.seed)
    p = bound.numpy()
    p["face_ids"] = carry[p["face_ids"]].astype(np.int32)
    ls = np.empty((len(carry), 3))
    ls[:, :2] = cfg.init_log_scale
    ls[:, 2] = cfg.init_normal_log_scale
    if data.init_log_scale_offset is not None:
        ls += np.asarray(data.init_log_scale_offset, np.float64)[:, None]
    p["log_scales"] = np.repeat(ls, cfg.per_face, axis=0).astype(np.float32)
    if cfg.init_colors:
        rgb = _project_colors(data, carry, images_f)
        p["sh"][:, 0, :] = np.repeat((rgb - 0.5) / SH_C0, cfg.per_face, axis=0)
    return p


def _project_colors(data: TrainingData, carry, images_f) -> np.ndarray:
    """Median colour of the masked pixels each face centroid projects to (first frame, all
    cameras; no visibility test — training corrects occluded faces)."""
    v = np.asarray(data.vertices[0], np.float64)
    f = np.asarray(data.faces)[carry]
    centroids = v[f].mean(axis=1)
    samples = np.full((len(data.cameras), len(carry), 3), np.nan)
    for ci, cam in enumerate(data.cameras):
        pc = centroids @ cam.R.T + cam.t
        uv = pc @ cam.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.round(uv[:, 0] / uv[:, 2]).astype(np.int64)
            w = np.round(uv[:, 1] / uv[:, 2]).astype(np.int64)
        ok = (pc[:, 2] > cam.near) & (u >= 0) & (u < cam.width) & (w >= 0) & (w < cam.height)
        img, mask = images_f(ci, 0)
        ok_idx = np.nonzero(ok)[0]
        inside = mask[w[ok_idx], u[ok_idx]]
        idx = ok_idx[inside]
        samples[ci, idx] = img[w[idx], u[idx]]
    rgb = np.nanmedian(samples, axis=0) if np.isfinite(samples).any() else np.full((len(carry), 3), 0.5)
    return np.where(np.isfinite(rgb), rgb, 0.5).clip(0.02, 0.98)


def fit_appearance(data: TrainingData, cfg: TrainConfig | None = None, progress=None, device="cpu"):
    """Train; returns (:class:`AppearanceModel`, history dict with per-iteration ``loss``,
    ``psnr`` (masked pixels), ``gaussians`` and ``wall_s``). ``progress(it, total, loss, psnr)``
    is called after every iteration (``psnr`` a running mean over the last 20)."""
    cfg = cfg or TrainConfig()
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    C, T = data.images.shape[:2]
    scale255 = data.images.dtype == np.uint8

    def images_f(ci, ti):
        img = data.images[ci, ti].astype(np.float64)
        img = img / 255.0 if scale255 else img
        mask = np.ones(img.shape[:2], bool) if data.masks is None else np.asarray(data.masks[ci, ti], bool)
        return img, mask

    params = _initial_params(data, cfg, images_f)
    faces_wp = wp.array(np.asarray(data.faces, np.int32), dtype=int, device=device)
    verts_wp = [wp.array(np.asarray(v, np.float32), dtype=float, device=device) for v in data.vertices]
    carry = data.carrying()
    carry_index = np.full(len(data.faces), -1, np.int64)
    carry_index[carry] = np.arange(len(carry))

    mlp = feats = mlp_opt = None
    if cfg.shadow:
        mlp = ShadowMLP(hidden=cfg.shadow_hidden, seed=cfg.seed)
        mlp_opt = NumpyAdam(mlp.params, cfg.lr_shadow)
        feats = [face_features(v, data.faces, carry, cfg.ao_rays, cfg.ao_distance, device) for v in data.vertices]
    A = np.tile(np.eye(3), (C, 1, 1))
    b = np.zeros((C, 3))
    color_params = {"A": A, "b": b}
    color_opt = NumpyAdam(color_params, cfg.lr_color)

    max_count = cfg.max_gaussians or 3 * len(params["face_ids"])
    bound = BoundGaussians.from_numpy(**{k: params[k] for k in ("face_ids",) + PARAM_NAMES}, device=device)
    opt = Adam(bound.trainable(), lr=cfg.lr)
    grad_accum = np.zeros(bound.count)
    grad_denom = np.zeros(bound.count)
    d_start = int(cfg.densify_start * cfg.iterations)
    d_stop = int(cfg.densify_stop * cfg.iterations)
    history = {"loss": [], "psnr": [], "gaussians": []}
    recent = []
    def decayed(base, name):
        return base * cfg.lr_decay.get(name, 1.0) ** ((it - 1) / max(1, cfg.iterations - 1))

    for it in range(1, cfg.iterations + 1):
        opt.lr = {k: decayed(v, k) for k, v in cfg.lr.items()}
        color_opt.lr = decayed(cfg.lr_color, "color")
        if mlp_opt is not None:
            mlp_opt.lr = decayed(cfg.lr_shadow, "shadow")
        ti = int(rng.integers(T))
        ci = int(rng.integers(C))
        cam = data.cameras[ci]
        if cfg.background == "random":
            bg = rng.random(3)
        else:
            bg = np.full(3, 0.0 if cfg.background == "black" else 1.0)
        img, mask = images_f(ci, ti)
        target = np.where(mask[..., None], img, bg)

        g = bind_to_mesh(bound, verts_wp[ti], faces_wp)
        if mlp is not None:
            sh_np = bound.sh.numpy()
            x = feats[ti][carry_index[bound.face_ids.numpy()]]
            s = mlp.forward(x)
            g.sh = wp.array(apply_shading(sh_np, s).astype(np.float32), dtype=float, device=device)
        degree = min(cfg.sh_degree, (it - 1) // max(1, cfg.sh_increase_every))
        r = render(g, cam, background=(0.0, 0.0, 0.0), sh_degree=degree)
        color, alpha = r.color_numpy().astype(np.float64), r.alpha_numpy().astype(np.float64)
        out, _ = _correct(color, alpha, A[ci], b[ci], bg)
        loss, d_out = photometric_loss(out, target, return_grad=True)
        d_color = d_out @ A[ci]
        d_alpha = d_out @ (b[ci] - bg)
        grads = render_backward(r, d_color.astype(np.float32), d_alpha.astype(np.float32))
        bgrads = bind_to_mesh_backward(bound, verts_wp[ti], faces_wp, grads)
        if mlp is not None:
            d_sh, d_s = apply_shading_backward(sh_np, s, grads.sh.numpy())
            bgrads.sh = wp.array(d_sh.astype(np.float32), dtype=float, device=device)
            mlp_opt.step(mlp.backward(d_s))
        opt.step({k: getattr(bgrads, k) for k in PARAM_NAMES})
        if cfg.color_correction != "none" and ci != 0:
            flat = d_out.reshape(-1, 3)
            dA = np.zeros((C, 3, 3))
            db = np.zeros((C, 3))
            dA[ci] = flat.T @ color.reshape(-1, 3)
            db[ci] = (flat * alpha.reshape(-1, 1)).sum(0)
            if cfg.color_correction == "gain":
                dA[ci] *= np.eye(3)
            color_opt.step({"A": dA, "b": db})
            # Adam moments of the other cameras decay but their zero gradient moves them only
            # through momentum; camera 0 is never touched.
            A[0], b[0] = np.eye(3), 0.0

        vis = r.radii.numpy() > 0
        g2d = np.linalg.norm(grads.means2d.numpy(), axis=1) * 0.5 * max(cam.width, cam.height)
        grad_accum[vis] += g2d[vis]
        grad_denom[vis] += 1

        value_psnr = psnr(out, target, mask) if mask.any() else float("nan")
        history["loss"].append(float(loss))
        history["psnr"].append(float(value_psnr))
        recent = (recent + [value_psnr])[-20:]

        if d_start <= it < d_stop and it % cfg.densify_every == 0:
            cur = bound.numpy()
            avg = grad_accum / np.maximum(grad_denom, 1)
            new, src, is_new = densify_and_prune(cur, avg, cfg, rng, max_count)
            bound = BoundGaussians.from_numpy(**{k: new[k] for k in ("face_ids",) + PARAM_NAMES}, device=device)
            old_m, old_v = opt.m, opt.v
            opt = Adam(bound.trainable(), lr=cfg.lr)
            opt.t = it
            for k in PARAM_NAMES:
                for store, old in ((opt.m, old_m), (opt.v, old_v)):
                    o = old[k].numpy()[src]
                    o[is_new] = 0.0
                    store[k] = wp.array(np.ascontiguousarray(o), dtype=float, device=device)
            grad_accum = np.zeros(bound.count)
            grad_denom = np.zeros(bound.count)
        history["gaussians"].append(int(bound.count))
        if progress is not None:
            progress(it, cfg.iterations, float(loss), float(np.nanmean(recent)))

    final = bound.numpy()
    model = AppearanceModel(final, mlp, A.copy(), b.copy(), cfg.ao_rays, cfg.ao_distance)
    history["wall_s"] = time.perf_counter() - t0
    return model, history
