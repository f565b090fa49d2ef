"""Stage `render[motion]`: the fitted Gaussians re-bound to a simulated motion's body and garment,
rendered from the capture's cameras and a turntable camera.

Reads `simulate/<motion>/garment.npz` (`positions` (N,V,3), `body_vertices` (N,Vb,3),
`frame_start`, `fps`) and `fit_appearance/appearance.npz`. Publishes

* `frames/<camera>/<frame:05d>.png` — 8-bit RGBA, straight (un-premultiplied) colour, frame =
  the motion's absolute frame number (`frame_start + i`); capture cameras use their learned colour
  correction, the `turntable` camera none;
* `no_shadow/<camera>/<frame:05d>.png` — the same from the no-shadow ablation model (capture
  cameras only; when the fit has one and `no_shadow` is on);
* `exr/<camera>/<frame:05d>.exr` — float32 RGBA (premultiplied, uncompressed scanline OpenEXR
  written by :func:`write_exr`: the venv's OpenCV has no OpenEXR codec), when `exr = true`;
* `preview.mp4` — the turntable (or the first camera) over grey, mp4v;
* `render.json` — cameras, frames, paths, ms per frame.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

from pipeline.stage import Stage, StageError, StageOutput, positive, register

REPORT = "render.json"


@dataclass(frozen=True)
class RenderParams:
    cameras: list[str] = field(default_factory=list, metadata={"help": "capture cameras to render (empty: all)"})
    turntable: bool = True
    turntable_turns: float = field(default=1.0, metadata={"help": "turns of the turntable camera over the motion"})
    shadow: bool = True
    no_shadow: bool = field(default=True, metadata={"help": "also render the no-shadow ablation (for eval)"})
    exr: bool = False
    video: bool = True
    frame_step: int = field(default=1, metadata={"check": positive})
    max_frames: int = field(default=0, metadata={"help": "render only the first N frames (0 = all)"})
    device: str = "cpu"


def check_motion_matches_fit(arrays, cap, body, garment) -> None:
    """A simulated motion's body (N,Vb,3) and garment (N,Vg,3) must have the vertex counts
    of the meshes the Gaussians were fitted on (their face ids index those meshes)."""
    if body.shape[1] != int(arrays["num_body_vertices"]) or garment.shape[1] != len(cap["garment_frames"][0]):
        raise StageError("simulate output does not match the fitted meshes' vertex counts")


def posed_gaussians(model, cap, body_vertices, garment_vertices, device="cpu", shadow=True, bound=None):
    """The fitted Gaussians on one frame of a motion: (vertices, faces, solver Gaussians).

    The mesh is body then garment (`fit_appearance.combined_mesh`), the Gaussians' parent
    faces index it, and `model.gaussians` applies the binding (solver/gaussians/binding.py:
    position = k R_f t + c_f, scale = k exp(s), rotation = q_f (x) q) and, with ``shadow``,
    the pose's shading. Shared by `render` (images) and `bake` (time-sampled splats)."""
    from stages.fit_appearance import combined_mesh

    verts, faces = combined_mesh(cap, body_vertices, garment_vertices)
    return verts, faces, model.gaussians(verts, faces, device, shadow=shadow, bound=bound)


def turntable_camera(cams, angle: float):
    """A camera on the capture rig's mean circle (radius, height, look-at height), at ``angle``."""
    import numpy as np

    from solver.gaussians import Camera

    centers = np.stack([c.center for c in cams])
    look = np.stack([c.R[2] for c in cams])
    radius = float(np.linalg.norm(centers[:, [0, 2]], axis=1).mean())
    height = float(centers[:, 1].mean())
    # Height each optical axis crosses at the rig axis (closest approach to the vertical line).
    s = np.linalg.norm(centers[:, [0, 2]], axis=1) / np.maximum(np.linalg.norm(look[:, [0, 2]], axis=1), 1e-9)
    target_y = float((centers[:, 1] + s * look[:, 1]).mean())
    c0 = cams[0]
    eye = (radius * np.sin(angle), height, radius * np.cos(angle))
    return Camera.look_at(eye, (0.0, target_y, 0.0), (0.0, 1.0, 0.0), c0.K[0, 0], c0.K[1, 1], c0.width, c0.height)


def write_exr(path, rgba) -> None:
    """Write float32 RGBA (H,W,4) as an uncompressed scanline OpenEXR file.

    OpenCV writes EXR only when built with OpenEXR (the venv's opencv-python-headless 5.1 is
    not), so this is the format written directly: header, offset table, one line per block,
    channels in alphabetical order (A, B, G, R), pixel type FLOAT."""
    import struct

    import numpy as np

    rgba = np.ascontiguousarray(np.asarray(rgba, np.float32))
    h, w = rgba.shape[:2]

    def attr(name, kind, value):
        return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value

    chans = b"".join(c.encode() + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for c in "ABGR") + b"\0"
    box = struct.pack("<4i", 0, 0, w - 1, h - 1)
    header = (b"\x76\x2f\x31\x01" + struct.pack("<i", 2) + attr("channels", "chlist", chans)
              + attr("compression", "compression", b"\0") + attr("dataWindow", "box2i", box)
              + attr("displayWindow", "box2i", box) + attr("lineOrder", "lineOrder", b"\0")
              + attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
              + attr("screenWindowCenter", "v2f", struct.pack("<2f", 0.0, 0.0))
              + attr("screenWindowWidth", "float", struct.pack("<f", 1.0)) + b"\0")
    planar = rgba[..., [3, 2, 1, 0]].transpose(0, 2, 1)  # (H, channel A,B,G,R, W)
    line_bytes = 4 * w * 4
    start = len(header) + 8 * h
    offsets = start + np.arange(h, dtype=np.uint64) * (8 + line_bytes)
    with open(path, "wb") as fh:
        fh.write(header)
        fh.write(offsets.astype("<u8").tobytes())
        for y in range(h):
            fh.write(struct.pack("<ii", y, line_bytes))
            fh.write(planar[y].astype("<f4").tobytes())


def read_exr(path):
    """Read back what :func:`write_exr` writes (uncompressed FLOAT scanlines) -> (H,W,C) in
    alphabetical channel order, and the channel names."""
    import struct

    import numpy as np

    data = open(path, "rb").read()
    if data[:4] != b"\x76\x2f\x31\x01":
        raise ValueError(f"{path}: not an OpenEXR file")
    pos, attrs = 8, {}
    while data[pos] != 0:
        name_end = data.index(b"\0", pos)
        kind_end = data.index(b"\0", name_end + 1)
        size = struct.unpack_from("<i", data, kind_end + 1)[0]
        attrs[data[pos:name_end].decode()] = data[kind_end + 5:kind_end + 5 + size]
        pos = kind_end + 5 + size
    pos += 1
    chans, q = [], 0
    raw = attrs["channels"]
    while raw[q] != 0:
        e = raw.index(b"\0", q)
        chans.append((raw[q:e].decode(), struct.unpack_from("<i", raw, e + 1)[0]))
        q = e + 17
    if attrs["compression"] != b"\0" or any(t != 2 for _, t in chans):
        raise ValueError(f"{path}: only uncompressed FLOAT files are read")
    x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    offsets = np.frombuffer(data, "<u8", h, pos)
    out = np.zeros((h, len(chans), w), np.float32)
    for off in offsets:
        y, size = struct.unpack_from("<ii", data, int(off))
        out[y - y0] = np.frombuffer(data, "<f4", len(chans) * w, int(off) + 8).reshape(len(chans), w)
    return out.transpose(0, 2, 1), [c for c, _ in chans]


def to_rgba8(rgb_premult, alpha):
    import numpy as np

    a = alpha[..., None]
    straight = np.where(a > 1e-6, rgb_premult / np.maximum(a, 1e-6), 0.0)
    rgba = np.concatenate([straight.clip(0, 1), a.clip(0, 1)], axis=-1)
    return np.round(rgba * 255).astype(np.uint8)


def read_rgba_premultiplied(path):
    """A PNG written by this stage -> premultiplied float RGB (H,W,3), alpha (H,W)."""
    import cv2
    import numpy as np

    bgra = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if bgra is None or bgra.ndim != 3 or bgra.shape[2] != 4:
        raise StageError(f"{path}: not an RGBA PNG")
    rgba = bgra[..., [2, 1, 0, 3]].astype(np.float64) / 255.0
    return rgba[..., :3] * rgba[..., 3:], rgba[..., 3]


@register
class Render(Stage):
    name = "render"
    version = 2
    Params = RenderParams
    fan_out = "motion"
    outputs = (REPORT,)
    description = "PNG/EXR frames from the capture cameras + turntable, preview.mp4"

    @classmethod
    def needs(cls, params, project, motion=None):
        return {"fit": StageOutput("fit_appearance"), "ingest": StageOutput("ingest"),
                "simulate": StageOutput("simulate", same_motion=True)}

    def run(self, ctx):
        import time

        import cv2
        import numpy as np
        import warp as wp

        from stages.fit_appearance import load_appearance, solver_cameras
        from stages.ingest import load_ingested

        wp.config.quiet = True
        wp.config.log_level = getattr(wp, "LOG_WARNING", 30)
        p = ctx.params
        cap = load_ingested(ctx.input("ingest"))
        cap.require_cameras("render")
        model, ablation, arrays = load_appearance(ctx.input("fit"))
        with np.load(ctx.input("simulate") / "garment.npz", allow_pickle=False) as data:
            garment = data["positions"].astype(np.float64)
            body = data["body_vertices"].astype(np.float64)
            frame_start = int(data["frame_start"])
        check_motion_matches_fit(arrays, cap, body, garment)
        cams = solver_cameras(cap)
        names = [str(n) for n in cap["camera_names"]]
        chosen = list(p.cameras) or names
        unknown = sorted(set(chosen) - set(names))
        if unknown:
            raise StageError(f"[render] unknown cameras {unknown} (capture has {names})")
        frames = list(range(0, len(garment), p.frame_step))
        if p.max_frames:
            frames = frames[:p.max_frames]
        views = [(n, names.index(n)) for n in chosen] + ([("turntable", None)] if p.turntable else [])
        for name, _ in views:
            (ctx.out / "frames" / name).mkdir(parents=True, exist_ok=True)
        do_ablation = p.no_shadow and ablation is not None
        bound = model.bound(p.device)
        bound_ab = ablation.bound(p.device) if do_ablation else None
        video_view = "turntable" if p.turntable else views[0][0]
        video_frames = []
        timings = []
        faces = None
        for k, i in enumerate(frames):
            t0 = time.perf_counter()
            verts, faces, g = posed_gaussians(model, cap, body[i], garment[i], p.device, shadow=p.shadow, bound=bound)
            g_ab = ablation.gaussians(verts, faces, p.device, shadow=False, bound=bound_ab) if do_ablation else None
            frame = frame_start + i
            for name, ci in views:
                cam = cams[ci] if ci is not None else turntable_camera(cams, 2 * np.pi * p.turntable_turns * k / max(1, len(frames)))
                rgb, alpha = model.render(verts, faces, cam, ci, device=p.device, gaussians=g)
                rgba = to_rgba8(rgb, alpha)
                cv2.imwrite(str(ctx.out / "frames" / name / f"{frame:05d}.png"), rgba[..., [2, 1, 0, 3]])
                if p.exr:
                    (ctx.out / "exr" / name).mkdir(parents=True, exist_ok=True)
                    write_exr(ctx.out / "exr" / name / f"{frame:05d}.exr", np.concatenate([rgb, alpha[..., None]], -1))
                if name == video_view:
                    grey = rgb + (1 - alpha[..., None]) * 0.5
                    video_frames.append(np.round(grey.clip(0, 1) * 255).astype(np.uint8)[..., ::-1])
                if do_ablation and ci is not None:
                    (ctx.out / "no_shadow" / name).mkdir(parents=True, exist_ok=True)
                    rgb2, alpha2 = ablation.render(verts, faces, cam, ci, device=p.device, gaussians=g_ab)
                    cv2.imwrite(str(ctx.out / "no_shadow" / name / f"{frame:05d}.png"), to_rgba8(rgb2, alpha2)[..., [2, 1, 0, 3]])
            timings.append(time.perf_counter() - t0)
            ctx.progress(k + 1, len(frames), f"frame {frame}")
        video = None
        if p.video and video_frames:
            h, w = video_frames[0].shape[:2]
            writer = cv2.VideoWriter(str(ctx.out / "preview.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                     float(cap.fps) / p.frame_step, (w, h))
            for f in video_frames:
                writer.write(np.ascontiguousarray(f))
            writer.release()
            video = "preview.mp4"
        renders = len(views) + (len(views) - int(p.turntable) if do_ablation else 0)
        report = {
            "motion": ctx.motion["name"] if ctx.motion else None, "frame_start": frame_start,
            "frames": [frame_start + i for i in frames], "cameras": [n for n, _ in views],
            "no_shadow": bool(do_ablation), "exr": p.exr, "video": video, "device": p.device,
            "gaussians": int(model.count), "width": int(cams[0].width), "height": int(cams[0].height),
            "renders_per_frame": renders,
            "png": "frames/<camera>/<frame:05d>.png",
        }
        (ctx.out / REPORT).write_text(json.dumps(report, indent=1))
        # clock readings in the provenance file: the same inputs write the same render.json
        ctx.record(device=p.device, frames=len(frames), views=len(views),
                   ms_per_frame_all_views=1000 * float(np.mean(timings)) if timings else None,
                   ms_per_render=1000 * float(np.mean(timings)) / renders if timings else None)
