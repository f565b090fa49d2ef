"""Stage `fit_appearance`: Gaussians bound to the body and garment triangles, fitted to the
capture's images of the training clip (solver/gaussians/train.py), with quasi-shadowing.

Publishes
* `gaussians.usdc` — /Avatar/Gaussians/Body and /Avatar/Gaussians/Garment with binding
  primvars, positions at the first training frame's pose, colours unshaded (the shading is
  per pose; `render` recomputes it);
* `gaussians_body.ply`, `gaussians_garment.ply` — one 3DGS .ply per splat prim (the USD's
  /Avatar/Gaussians/Body and /Avatar/Gaussians/Garment), same pose;
* `appearance.npz` — the raw bound parameters (face ids into the combined mesh = body faces then
  garment faces), per-camera colour correction and the shadow MLP weights; keys without prefix
  are the main model, keys prefixed `noshadow_` the ablation model trained without shading
  (ablation = "retrain": the same data, seed and iteration count, shading off);
* `train.json` — loss/PSNR curves, wall time, device, Gaussian counts.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register

ARRAYS = "appearance.npz"
REPORT = "train.json"


@dataclass(frozen=True)
class FitAppearanceParams:
    train_clip: str = "train"
    frames: list[int] = field(default_factory=list, metadata={"help": "clip-relative training frames (empty: every frame_step-th)"})
    frame_step: int = field(default=12, metadata={"check": positive, "help": "take every k-th frame of the clip"})
    iterations: int = field(default=600, metadata={"check": positive})
    sh_degree: int = field(default=0, metadata={"choices": (0, 1, 2, 3)})
    shadow: bool = True
    ablation: str = field(default="retrain", metadata={"choices": ("retrain", "none"), "help": "also fit a model without shading"})
    body_faces: int = field(default=4000, metadata={"help": "body faces carrying Gaussians (random subset, 0 = all)"})
    color_correction: str = field(default="affine", metadata={"choices": ("affine", "gain", "none")})
    ao_rays: int = field(default=32, metadata={"check": positive})
    ao_distance: float = field(default=0.3, metadata={"check": positive})
    device: str = "cpu"
    seed: int = 0


def combined_mesh(cap, body_vertices, garment_vertices):
    """(vertices (T, Vb+Vg, 3), faces (Fb+Fg, 3)) of body then garment."""
    import numpy as np

    bf = np.asarray(cap["body_faces"], np.int64)
    gf = np.asarray(cap["garment_faces"], np.int64)
    nb = body_vertices.shape[-2]
    return np.concatenate([body_vertices, garment_vertices], axis=-2), np.concatenate([bf, gf + nb])


def body_frames(cap, window):
    """Posed body vertices for a slice of the capture's frames (rig, else body meshes)."""
    from stages.motion import pose_body

    if "rig_local_transforms" in cap.arrays:
        return pose_body(cap, cap["rig_local_transforms"][window])
    if "body_frames" in cap.arrays:
        return cap["body_frames"][window]
    raise StageError("capture has neither a body rig nor body meshes")


def solver_cameras(cap):
    from solver.gaussians import Camera

    return [Camera(K=K, R=R, t=t, width=int(s[0]), height=int(s[1]))
            for K, R, t, s in zip(cap["camera_K"], cap["camera_R"], cap["camera_t"], cap["camera_size"])]


def splat_sets(model, vertices, faces, num_body_faces, device="cpu"):
    """usd_io.GaussianSplats for the body and the garment, posed on ``vertices``."""
    import numpy as np
    import usd_io

    g = model.gaussians(vertices, faces, device, shadow=False).numpy()
    p = model.params
    ids = p["face_ids"].astype(np.int64)
    sets = {}
    for name, sel, base in (("body", ids < num_body_faces, 0), ("garment", ids >= num_body_faces, num_body_faces)):
        if not sel.any():
            continue
        sets[name] = usd_io.GaussianSplats.from_raw(
            g["means"][sel], g["quats"][sel], g["log_scales"][sel], g["opacity_logits"][sel], g["sh"][sel],
            parent_face_index=(ids[sel] - base).astype(np.int32), local_offsets=p["offsets"][sel],
            local_rotations=p["quats"][sel] / np.linalg.norm(p["quats"][sel], axis=1, keepdims=True),
            local_log_scales=p["log_scales"][sel])
    return sets


@register
class FitAppearance(Stage):
    name = "fit_appearance"
    version = 3
    Params = FitAppearanceParams
    outputs = ("gaussians.usdc", ARRAYS, REPORT)   # and gaussians_<part>.ply for each part with Gaussians
    description = "mesh-bound Gaussians fitted to the training images (+ no-shadow ablation)"

    @classmethod
    def needs(cls, params, project):
        return {"ingest": StageOutput("ingest")}

    def run(self, ctx):
        import time

        import numpy as np
        import warp as wp

        import usd_io
        from solver.gaussians.train import TrainConfig, TrainingData, fit_appearance
        from stages.ingest import load_ingested

        wp.config.quiet = True
        wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
        p = ctx.params
        cap = load_ingested(ctx.input("ingest"))
        cap.require_cameras("fit_appearance")
        window = cap.clip_slice(p.train_clip)
        clip_len = window.stop - window.start
        rel = list(p.frames) if p.frames else list(range(0, clip_len, p.frame_step))
        if not rel or min(rel) < 0 or max(rel) >= clip_len:
            raise StageError(f"[fit_appearance] frames {rel} outside clip {p.train_clip!r} (0..{clip_len - 1})")
        idx = np.asarray(rel) + window.start
        data_img = cap.images()
        images = data_img["images"][:, idx]
        masks = data_img["masks"][:, idx] if "masks" in data_img else None
        body = body_frames(cap, idx)
        verts, faces = combined_mesh(cap, body, cap["garment_frames"][idx])
        nbf = len(cap["body_faces"])
        rng = np.random.default_rng(p.seed)
        if p.body_faces and p.body_faces < nbf:
            sub = np.sort(rng.choice(nbf, p.body_faces, replace=False))
        else:
            sub = np.arange(nbf)
        carry = np.concatenate([sub, np.arange(nbf, len(faces))])
        # Fewer body faces carry Gaussians than there are: each covers about nbf/len(sub) faces.
        offset = np.concatenate([np.full(len(sub), 0.5 * np.log(nbf / len(sub))), np.zeros(len(faces) - nbf)])
        data = TrainingData(solver_cameras(cap), images, masks, verts, faces, carry, offset)

        runs = [("", p.shadow)]
        if p.shadow and p.ablation == "retrain":
            runs.append(("noshadow_", False))
        arrays = {"faces": faces, "num_body_vertices": np.int64(body.shape[1]), "num_body_faces": np.int64(nbf),
                  "camera_names": cap["camera_names"], "train_frames": idx + int(cap["frame_range"][0])}
        report = {"device": p.device, "train_clip": p.train_clip,
                  "frames": [int(i) for i in idx + int(cap["frame_range"][0])],
                  "cameras": int(len(data.cameras)), "width": int(images.shape[3]), "height": int(images.shape[2])}
        models, wall = {}, {}
        t_all = time.perf_counter()
        total = p.iterations * len(runs)
        for k, (prefix, shadow) in enumerate(runs):
            cfg = TrainConfig(iterations=p.iterations, sh_degree=p.sh_degree, shadow=shadow, seed=p.seed,
                              color_correction=p.color_correction, ao_rays=p.ao_rays, ao_distance=p.ao_distance)
            label = "shadow" if shadow else "no shadow"

            def progress(it, n, loss, value, k=k, label=label):
                ctx.progress(k * p.iterations + it, total, f"{label} it {it}/{n} PSNR {value:.2f} dB")

            model, hist = fit_appearance(data, cfg, progress=progress, device=p.device)
            models[prefix] = model
            arrays.update({prefix + key: v for key, v in model.to_arrays().items()})
            ids = model.params["face_ids"]
            wall[prefix or "model"] = hist["wall_s"]
            entry = {"shadow": shadow, "iterations": p.iterations,
                     "gaussians": int(model.count), "gaussians_body": int((ids < nbf).sum()),
                     "gaussians_garment": int((ids >= nbf).sum()), "loss": hist["loss"], "psnr": hist["psnr"],
                     "gaussians_curve": hist["gaussians"],
                     "final_psnr_mean20": float(np.nanmean(hist["psnr"][-20:]))}
            report["model" if prefix == "" else "no_shadow"] = entry
        wall_all = time.perf_counter() - t_all
        report["gaussians"] = report["model"]["gaussians"]

        with open(ctx.out / ARRAYS, "wb") as fh:
            np.savez(fh, **arrays)
        model = models[""]
        sets = splat_sets(model, verts[0], faces, nbf, p.device)
        usd_io.write_gaussians(ctx.out / "gaussians.usdc", fps=cap.fps, provenance=ctx.provenance,
                               body=sets.get("body"), garment=sets.get("garment"))
        for part in ("body", "garment"):
            if sets.get(part) is not None:
                usd_io.write_gaussians_ply(ctx.out / f"gaussians_{part}.ply", sets[part])
        (ctx.out / REPORT).write_text(json.dumps(report, indent=1))
        ctx.record(device=p.device, gaussians=report["gaussians"], train_wall_s=round(wall_all, 2),
                   train_wall_s_each={k: round(v, 2) for k, v in wall.items()},
                   psnr=round(report["model"]["final_psnr_mean20"], 2))


def load_appearance(folder):
    """(main model, no-shadow model or None, arrays) from a fit_appearance output folder."""
    import numpy as np

    from solver.gaussians.train import AppearanceModel

    with np.load(folder / ARRAYS, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    main = AppearanceModel.from_arrays({k: v for k, v in arrays.items() if not k.startswith("noshadow_")})
    ablation = AppearanceModel.from_arrays(arrays, "noshadow_") if "noshadow_has_shadow" in arrays else None
    return main, ablation, arrays
