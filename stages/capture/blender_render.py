"""Multi-view images of the synthetic capture, rendered with Blender Cycles (``bpy`` 4.5 LTS).

Two halves in one file:

* **the script** (``main``), run by the Blender virtual environment's Python as a subprocess::

      .venv-blender/bin/python stages/capture/blender_render.py \\
          --scene scene.npz --cameras cameras.json --out DIR [--samples 16] [--seed 0]

  It imports only ``bpy``, ``numpy`` (< 2 there) and the standard library, never the project.
  It writes ``DIR/images/<cam>/<frame:06d>.png`` (RGB, 8 bit, sRGB) and
  ``DIR/masks/<cam>/<frame:06d>.png`` (8-bit grey: the body + garment alpha, 255 = covered)
  and ``DIR/render_log.json`` (timings, Blender version, settings).

* **the wrapper** :func:`render_with_blender`, called from the main environment: it writes the
  inputs to a temporary folder, runs the script and turns every failure into a
  :class:`BlenderRenderError` that says what to do.

Scene file (``scene.npz``), world units metres, Y up (no axis conversion is done: Blender's
world simply holds the same coordinates and the cameras are placed in them):

=====================  ==========================  ==========================================
key                    shape                       meaning
=====================  ==========================  ==========================================
``body_verts``         (N, Vb, 3) float            body vertices per frame (optional)
``body_faces``         (Fb, 3) int
``body_uv``            (Vb, 2) or (Fb, 3, 2)       per-vertex or per-corner UVs in [0, 1]
``garment_verts``      (N, Vg, 3) float            garment vertices per frame (optional)
``garment_faces``      (Fg, 3) int
``garment_uv``         (Vg, 2) or (Fg, 3, 2)
``frame_ids``          (N,) int                    file numbers (default 0 .. N-1)
``markers``            (M, 3) float                optional emissive spheres (calibration/tests)
``marker_radius``      () float                    their radius [m] (default 0.01)
=====================  ==========================  ==========================================

Cameras (``cameras.json``): the capture format's file, ``{"cameras": [{name, width, height,
K, R, t}, ...]}`` in OpenCV convention (x_cam = R x_world + t, x right, y down, z forward,
pixel (0, 0) the centre of the top-left pixel).

Look: a checker texture from the UVs on the body, stripes + checker on the garment (so
appearance fitting has texture to learn), Principled BSDF, one sun light with a small angular
diameter (sharp, ray-traced shadows: the garment shadows itself and the body) plus a dim
uniform world for fill; film is transparent so the alpha gives the mask, and the RGB image is
composited over a constant background colour.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_BLENDER_PYTHON = REPO_ROOT / ".venv-blender" / "bin" / "python"
BLENDER_PYTHON_ENV = "AVATARBAKE_BLENDER_PYTHON"
SCRIPT = Path(__file__).resolve()

INSTALL_HINT = (
    "create it with: python3.11 -m venv .venv-blender && "
    ".venv-blender/bin/pip install 'bpy==4.5.*'  (bpy 4.5 needs Python 3.11 and pins numpy<2), "
    f"or point ${BLENDER_PYTHON_ENV} at a Python that can import bpy"
)

DEFAULT_LOOK = {
    "background": [0.5, 0.5, 0.5],  # sRGB of the background behind the subject
    "sun_direction": [-0.35, -1.0, -0.45],  # direction light travels (world, Y up)
    "sun_strength": 3.0,
    "sun_angle_deg": 2.0,
    "world_strength": 0.25,
    "body_colors": [[0.80, 0.62, 0.50], [0.55, 0.40, 0.32]],
    "body_checker_scale": 12.0,
    "garment_colors": [[0.15, 0.30, 0.70], [0.85, 0.85, 0.80]],
    "garment_checker_scale": 16.0,
    "garment_stripe_scale": 6.0,
    "marker_color": [1.0, 1.0, 1.0],
    "marker_strength": 50.0,
}


class BlenderRenderError(RuntimeError):
    """The Blender environment is missing or a render failed."""


# ==============================================================================================
# PNG (8-bit grey / RGB), shared by both halves; no PIL in the Blender venv


def write_png(path, img: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3|4) uint8 array as PNG (deterministic bytes)."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    if img.ndim == 2:
        color_type, ch = 0, 1
    else:
        ch = img.shape[2]
        color_type = {3: 2, 4: 6}[ch]
    h, w = img.shape[:2]
    raw = b"".join(b"\x00" + img[y].tobytes() for y in range(h))

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, color_type, 0, 0, 0))
    data += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def read_png(path) -> np.ndarray:
    """Read an 8-bit non-interlaced grey/RGB/RGBA PNG (what :func:`write_png` writes)."""
    data = Path(path).read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    pos, idat, hdr = 8, b"", None
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos:pos + 4])
        tag, body = data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]
        pos += 12 + n
        if tag == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat += body
    w, h, depth, ctype, _, _, interlace = hdr
    if depth != 8 or interlace:
        raise ValueError(f"{path}: only 8-bit non-interlaced PNG supported")
    ch = {0: 1, 2: 3, 4: 2, 6: 4}[ctype]
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, 1 + w * ch)
    out = np.zeros((h, w * ch), dtype=np.int32)
    prev = np.zeros(w * ch, dtype=np.int32)
    for y in range(h):
        f, line = raw[y, 0], raw[y, 1:].astype(np.int32)
        cur = np.zeros_like(line)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        else:  # 1 (sub), 3 (average), 4 (paeth): sequential
            for x in range(w * ch):
                a = cur[x - ch] if x >= ch else 0
                b = prev[x]
                c = prev[x - ch] if x >= ch else 0
                if f == 1:
                    p = a
                elif f == 3:
                    p = (a + b) // 2
                else:
                    pa, pb, pc = abs(b - c), abs(a - c), abs(a + b - 2 * c)
                    p = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                cur[x] = (line[x] + p) & 255
        out[y] = cur
        prev = cur
    out = out.astype(np.uint8)
    return out.reshape(h, w) if ch == 1 else out.reshape(h, w, ch)


# ==============================================================================================
# camera conversion (pure numpy, testable without Blender)


def opencv_to_blender_camera(K, R, t, width, height, sensor_width=36.0):
    """OpenCV pinhole (K, world->camera R, t) -> Blender camera settings.

    Returns a dict: ``matrix_world`` (4x4, camera->world, Blender camera axes: x right, y up,
    looking down -Z), ``lens`` [mm], ``sensor_width`` [mm], ``sensor_fit`` ('HORIZONTAL'),
    ``shift_x`` and ``shift_y``. Square pixels only (fx == fy). OpenCV pixel (0, 0) is the centre of
    the top-left pixel, Blender's image spans [0, W] x [0, H] in pixel edges, so the principal
    point in edge coordinates is (cx + 0.5, cy + 0.5).
    """
    K = np.asarray(K, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if abs(K[0, 1]) > 1e-9 * fx:
        raise ValueError("camera K has skew; Blender cameras cannot represent it")
    R_cw = R.T
    C = -R.T @ t
    M = np.eye(4)
    M[:3, :3] = R_cw @ np.diag([1.0, -1.0, -1.0])
    M[:3, 3] = C
    if abs(fx - fy) > 1e-6 * fx:
        raise ValueError(f"camera has fx != fy ({fx} vs {fy}); non-square pixels are not supported")
    # Blender: with sensor_fit HORIZONTAL the sensor width spans the image width and lens
    # shifts are in units of that fitted dimension (the width), for portrait images too.
    lens = fx * sensor_width / width
    shift_x = (width / 2.0 - (cx + 0.5)) / float(width)
    shift_y = ((cy + 0.5) - height / 2.0) / float(width)
    return {
        "matrix_world": M,
        "lens": lens,
        "sensor_width": sensor_width,
        "sensor_fit": "HORIZONTAL",
        "shift_x": shift_x,
        "shift_y": shift_y,
    }


def project_opencv(K, R, t, X) -> np.ndarray:
    """(M, 3) world points -> (M, 2) OpenCV pixel coordinates."""
    Xc = np.asarray(X, dtype=np.float64) @ np.asarray(R, dtype=np.float64).T + np.asarray(t, dtype=np.float64)
    uvw = Xc @ np.asarray(K, dtype=np.float64).T
    return uvw[:, :2] / uvw[:, 2:3]


# ==============================================================================================
# main-environment wrapper


def blender_python() -> Path:
    """The Python of the Blender venv ($AVATARBAKE_BLENDER_PYTHON or <repo>/.venv-blender)."""
    env = os.environ.get(BLENDER_PYTHON_ENV)
    return Path(env) if env else DEFAULT_BLENDER_PYTHON


def blender_available() -> tuple[bool, str]:
    """(True, '') when the Blender venv exists and imports bpy; else (False, reason)."""
    py = blender_python()
    if not py.exists():
        return False, f"Blender venv python not found at {py}; {INSTALL_HINT}"
    try:
        r = subprocess.run([str(py), "-c", "import bpy, numpy; print(bpy.app.version_string)"],
                           capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return False, f"cannot run {py}: {e}"
    if r.returncode != 0:
        return False, f"{py} cannot import bpy: {r.stderr.strip()[-500:]}; {INSTALL_HINT}"
    return True, ""


def write_scene_npz(path, scene: dict) -> None:
    allowed = {"body_verts", "body_faces", "body_uv", "garment_verts", "garment_faces", "garment_uv",
               "frame_ids", "markers", "marker_radius"}
    unknown = set(scene) - allowed
    if unknown:
        raise ValueError(f"unknown scene keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    arrays = {}
    for k, v in scene.items():
        if v is None:
            continue
        a = np.asarray(v)
        if a.dtype.kind == "f":
            if not np.all(np.isfinite(a)):
                raise ValueError(f"scene[{k!r}] contains NaN or inf")
            a = a.astype(np.float32)
        elif a.dtype.kind in "iu":
            a = a.astype(np.int64)
        arrays[k] = a
    n = None
    for part in ("body", "garment"):
        if f"{part}_verts" in arrays:
            v = arrays[f"{part}_verts"]
            if v.ndim != 3 or v.shape[2] != 3:
                raise ValueError(f"scene['{part}_verts'] must be (N, V, 3), got {v.shape}")
            if f"{part}_faces" not in arrays:
                raise ValueError(f"scene['{part}_faces'] missing")
            f = arrays[f"{part}_faces"]
            if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= v.shape[1]:
                raise ValueError(f"scene['{part}_faces'] must be (F, 3) indices into {v.shape[1]} vertices")
            if n is not None and v.shape[0] != n:
                raise ValueError("body_verts and garment_verts have different frame counts")
            n = v.shape[0]
    if n is None and "markers" not in arrays:
        raise ValueError("scene has nothing to render (no body_verts, garment_verts or markers)")
    np.savez(path, **arrays)


def render_with_blender(
    scene: dict,
    cameras,
    out_dir,
    samples: int = 16,
    *,
    seed: int = 0,
    denoise: str = "auto",
    threads: int = 0,
    look: dict | None = None,
    timeout_s: float | None = None,
    python: str | os.PathLike | None = None,
    keep_inputs: bool = False,
) -> dict:
    """Render ``scene`` from ``cameras`` with Blender Cycles into ``out_dir``.

    Args:
        scene: dict of numpy arrays, the keys of the module docstring's table.
        cameras: the capture's cameras.json content (``{"cameras": [...]}``) or the list itself.
        out_dir: gets ``images/<cam>/<frame:06d>.png``, ``masks/<cam>/<frame:06d>.png`` and
            ``render_log.json``.
        samples: Cycles samples per pixel (CPU path tracing).
        seed: Cycles sampling seed (renders are deterministic for a given seed).
        denoise: "auto" (OpenImageDenoise when Blender has it), "oidn" (required) or "off".
        threads: CPU render threads, 0 = Blender's automatic choice.
        look: overrides of :data:`DEFAULT_LOOK` (colours, light).
        timeout_s: kill the render after this many seconds (None: no limit).
        python: the Blender venv's python (default: :func:`blender_python`).
        keep_inputs: leave the written scene.npz / cameras.json in ``out_dir/_inputs``.

    Returns:
        the parsed ``render_log.json`` (per-image seconds, Blender version, settings, files).

    Raises:
        BlenderRenderError: the Blender venv is missing, or the render failed (with its log tail).
        ValueError: bad scene arrays or cameras.
    """
    py = Path(python) if python else blender_python()
    if not py.exists():
        raise BlenderRenderError(f"Blender venv python not found at {py}; {INSTALL_HINT}")
    if denoise not in ("auto", "oidn", "off"):
        raise ValueError("denoise must be 'auto', 'oidn' or 'off'")
    cams = cameras["cameras"] if isinstance(cameras, dict) else list(cameras)
    _check_cameras(cams)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="avatarbake-blender-"))
    try:
        write_scene_npz(tmp / "scene.npz", scene)
        (tmp / "cameras.json").write_text(json.dumps({"cameras": [_jsonable_camera(c) for c in cams]}))
        (tmp / "look.json").write_text(json.dumps({**DEFAULT_LOOK, **(look or {})}))
        cmd = [str(py), str(SCRIPT), "--scene", str(tmp / "scene.npz"), "--cameras", str(tmp / "cameras.json"),
               "--out", str(out_dir), "--samples", str(int(samples)), "--seed", str(int(seed)),
               "--denoise", denoise, "--threads", str(int(threads)), "--look", str(tmp / "look.json")]
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=str(tmp))
        except subprocess.TimeoutExpired as e:
            raise BlenderRenderError(f"Blender render timed out after {timeout_s} s: {' '.join(cmd)}") from e
        except OSError as e:
            raise BlenderRenderError(f"cannot run the Blender venv python {py}: {e}; {INSTALL_HINT}") from e
        if r.returncode != 0:
            tail = (r.stdout[-2000:] + "\n" + r.stderr[-4000:]).strip()
            raise BlenderRenderError(f"Blender render failed (exit {r.returncode}):\n{tail}")
        log_path = out_dir / "render_log.json"
        if not log_path.exists():
            raise BlenderRenderError(f"Blender render wrote no {log_path}:\n{r.stderr[-2000:]}")
        if keep_inputs:
            shutil.copytree(tmp, out_dir / "_inputs", dirs_exist_ok=True)
        return json.loads(log_path.read_text())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _check_cameras(cams):
    names = set()
    for c in cams:
        for k in ("name", "width", "height", "K", "R", "t"):
            if k not in c:
                raise ValueError(f"camera {c.get('name', '?')!r} lacks {k!r}")
        if c["name"] in names:
            raise ValueError(f"camera name {c['name']!r} defined twice")
        names.add(c["name"])
        R = np.asarray(c["R"], dtype=np.float64)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or np.abs(R @ R.T - np.eye(3)).max() > 1e-5 \
                or np.linalg.det(R) < 0:
            raise ValueError(f"camera {c['name']!r}: R must be a finite proper rotation")
        if np.asarray(c["K"]).shape != (3, 3) or np.asarray(c["t"]).shape != (3,):
            raise ValueError(f"camera {c['name']!r}: K must be 3x3 and t of length 3")
        if any(ch in str(c["name"]) for ch in "/\\") or str(c["name"]) in ("", ".", ".."):
            raise ValueError(f"camera name {c['name']!r} is not a valid folder name")


def _jsonable_camera(c):
    out = dict(c)
    for k in ("K", "R", "t"):
        out[k] = np.asarray(c[k], dtype=np.float64).tolist()
    out["width"], out["height"] = int(c["width"]), int(c["height"])
    return out


# ==============================================================================================
# the Blender side (runs inside the Blender venv)


def _srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _build_mesh(bpy, name, verts0, faces, uv):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts0.tolist(), [], faces.tolist())
    mesh.validate(clean_customdata=False)
    if uv is not None:
        layer = mesh.uv_layers.new(name="UVMap")
        uv = np.asarray(uv, dtype=np.float32)
        if uv.ndim == 2:  # per-vertex: expand to loops
            loop_vi = np.empty(len(mesh.loops), dtype=np.int32)
            mesh.loops.foreach_get("vertex_index", loop_vi)
            per_loop = uv[loop_vi]
        else:  # per-corner (F, 3, 2), loops are in face order for triangles
            per_loop = uv.reshape(-1, 2)
        layer.data.foreach_set("uv", per_loop.reshape(-1))
    for p in mesh.polygons:
        p.use_smooth = True
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _material(bpy, name, colors, checker_scale, stripe_scale=None):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    bsdf = nt.nodes.new("ShaderNodeBsdfPrincipled")
    bsdf.inputs["Roughness"].default_value = 0.7
    uvn = nt.nodes.new("ShaderNodeTexCoord")
    chk = nt.nodes.new("ShaderNodeTexChecker")
    chk.inputs["Scale"].default_value = float(checker_scale)
    c1, c2 = (_srgb_to_linear(c) for c in colors)
    chk.inputs["Color1"].default_value = (*c1, 1.0)
    chk.inputs["Color2"].default_value = (*c2, 1.0)
    nt.links.new(uvn.outputs["UV"], chk.inputs["Vector"])
    col = chk.outputs["Color"]
    if stripe_scale:
        wave = nt.nodes.new("ShaderNodeTexWave")
        wave.wave_type = "BANDS"
        wave.inputs["Scale"].default_value = float(stripe_scale)
        wave.inputs["Distortion"].default_value = 0.0
        nt.links.new(uvn.outputs["UV"], wave.inputs["Vector"])
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.inputs["Factor"].default_value = 0.35
        nt.links.new(col, mix.inputs["A"])
        nt.links.new(wave.outputs["Color"], mix.inputs["B"])
        col = mix.outputs["Result"]
    nt.links.new(col, bsdf.inputs["Base Color"])
    nt.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _emission_material(bpy, name, color, strength):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*_srgb_to_linear(color), 1.0)
    em.inputs["Strength"].default_value = float(strength)
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat


def _look_at_rotation(direction):
    """3x3 rotation whose local -Z points along ``direction``."""
    d = np.asarray(direction, dtype=np.float64)
    z = -d / np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _blender_main(args) -> int:
    import bpy
    from mathutils import Matrix

    t0 = time.perf_counter()
    data = np.load(args.scene, allow_pickle=False)
    cams = json.loads(Path(args.cameras).read_text())["cameras"]
    look = dict(DEFAULT_LOOK)
    if args.look:
        look.update(json.loads(Path(args.look).read_text()))
    out = Path(args.out)

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    cyc = scene.cycles
    cyc.device = "CPU"
    cyc.samples = int(args.samples)
    cyc.use_adaptive_sampling = False
    cyc.seed = int(args.seed)
    cyc.use_animated_seed = False
    cyc.max_bounces = 4
    cyc.diffuse_bounces = 2
    cyc.glossy_bounces = 2
    cyc.transmission_bounces = 2
    cyc.transparent_max_bounces = 4
    cyc.caustics_reflective = False
    cyc.caustics_refractive = False
    cyc.sample_clamp_indirect = 10.0
    try:
        cyc.pixel_filter_type = "BLACKMAN_HARRIS"
        cyc.filter_width = 1.5
    except (AttributeError, TypeError):
        pass
    denoiser = "off"
    if args.denoise != "off":
        import _cycles  # noqa: PLC0415

        has_oidn = bool(getattr(_cycles, "with_openimagedenoise", False))
        if args.denoise == "oidn" and not has_oidn:
            print("error: OpenImageDenoise requested but this Blender build lacks it", file=sys.stderr)
            return 2
        if has_oidn:
            cyc.use_denoising = True
            cyc.denoiser = "OPENIMAGEDENOISE"
            cyc.denoising_input_passes = "RGB_ALBEDO_NORMAL"
            cyc.denoising_prefilter = "ACCURATE"
            denoiser = "oidn"
    if denoiser == "off":
        cyc.use_denoising = False
    if args.threads > 0:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(args.threads)
    scene.render.film_transparent = True
    scene.render.use_persistent_data = True
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "8"
    scene.render.image_settings.compression = 0
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.display_settings.display_device = "sRGB"
    scene.render.dither_intensity = 0.0

    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    bg.inputs["Strength"].default_value = float(look["world_strength"])
    scene.world = world

    sun_data = bpy.data.lights.new("Sun", type="SUN")
    sun_data.energy = float(look["sun_strength"])
    sun_data.angle = math.radians(float(look["sun_angle_deg"]))
    sun = bpy.data.objects.new("Sun", sun_data)
    m = np.eye(4)
    m[:3, :3] = _look_at_rotation(look["sun_direction"])
    sun.matrix_world = Matrix(m.tolist())
    scene.collection.objects.link(sun)

    parts = []
    n_frames = None
    for part, colors, cs, ss in (
        ("body", look["body_colors"], look["body_checker_scale"], None),
        ("garment", look["garment_colors"], look["garment_checker_scale"], look["garment_stripe_scale"]),
    ):
        if f"{part}_verts" not in data:
            continue
        verts = data[f"{part}_verts"].astype(np.float64)
        faces = data[f"{part}_faces"].astype(np.int64)
        uv = data[f"{part}_uv"] if f"{part}_uv" in data else None
        obj = _build_mesh(bpy, part, verts[0], faces, uv)
        obj.data.materials.append(_material(bpy, f"{part}_mat", colors, cs, ss))
        parts.append((obj, verts))
        n_frames = verts.shape[0]
    if "markers" in data:
        radius = float(data["marker_radius"]) if "marker_radius" in data else 0.01
        mmat = _emission_material(bpy, "marker_mat", look["marker_color"], look["marker_strength"])
        for i, p in enumerate(np.asarray(data["markers"], dtype=np.float64).reshape(-1, 3)):
            bpy.ops.mesh.primitive_uv_sphere_add(radius=radius, location=tuple(p), segments=24, ring_count=12)
            ob = bpy.context.active_object
            ob.name = f"marker_{i}"
            ob.data.materials.append(mmat)
            for poly in ob.data.polygons:
                poly.use_smooth = True
    if n_frames is None:
        n_frames = 1
    frame_ids = data["frame_ids"].astype(np.int64) if "frame_ids" in data else np.arange(n_frames)
    if len(frame_ids) != n_frames:
        print(f"error: frame_ids has {len(frame_ids)} entries for {n_frames} frames", file=sys.stderr)
        return 2

    cam_objs = []
    for c in cams:
        conv = opencv_to_blender_camera(c["K"], c["R"], c["t"], c["width"], c["height"])
        cd = bpy.data.cameras.new(c["name"])
        cd.type = "PERSP"
        cd.lens_unit = "MILLIMETERS"
        cd.sensor_fit = conv["sensor_fit"]
        cd.sensor_width = conv["sensor_width"]
        cd.lens = conv["lens"]
        cd.shift_x = conv["shift_x"]
        cd.shift_y = conv["shift_y"]
        cd.clip_start = 0.01
        cd.clip_end = 1000.0
        co = bpy.data.objects.new(f"cam_{c['name']}", cd)
        co.matrix_world = Matrix(conv["matrix_world"].tolist())
        scene.collection.objects.link(co)
        cam_objs.append((c, co, conv))

    bg_srgb = np.asarray(look["background"], dtype=np.float64)
    tmp_png = out / "_render_tmp.png"
    per_image = []
    files = []
    t_setup = time.perf_counter() - t0
    for fi in range(n_frames):
        for obj, verts in parts:
            obj.data.vertices.foreach_set("co", verts[fi].astype(np.float32).reshape(-1))
            obj.data.update()
        for c, co, conv in cam_objs:
            ti = time.perf_counter()
            scene.camera = co
            scene.render.resolution_x = int(c["width"])
            scene.render.resolution_y = int(c["height"])
            scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
            scene.render.filepath = str(tmp_png)
            bpy.ops.render.render(write_still=True)
            rgba = _load_png_float(bpy, tmp_png)
            a = rgba[..., 3:4]
            # Blender writes straight (unassociated) alpha in sRGB PNGs: composite in sRGB space
            # over the background; the mask is the alpha itself
            rgb = rgba[..., :3] * a + bg_srgb[None, None] * (1.0 - a)
            name = f"{int(frame_ids[fi]):06d}.png"
            img_path = out / "images" / c["name"] / name
            mask_path = out / "masks" / c["name"] / name
            write_png(img_path, np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8))
            write_png(mask_path, np.clip(np.round(a[..., 0] * 255.0), 0, 255).astype(np.uint8))
            per_image.append(time.perf_counter() - ti)
            files.append([str(img_path.relative_to(out)), str(mask_path.relative_to(out))])
            print(f"rendered {c['name']} frame {int(frame_ids[fi])} in {per_image[-1]:.2f} s", flush=True)
    tmp_png.unlink(missing_ok=True)
    log = {
        "renderer": "Blender Cycles",
        "blender_version": bpy.app.version_string,
        "device": "CPU",
        "samples": int(args.samples),
        "seed": int(args.seed),
        "denoiser": denoiser,
        "threads": int(args.threads),
        "look": look,
        "frames": [int(f) for f in frame_ids],
        "cameras": [c["name"] for c in cams],
        "setup_s": t_setup,
        "per_image_s": per_image,
        "mean_image_s": float(np.mean(per_image)) if per_image else 0.0,
        "total_s": time.perf_counter() - t0,
        "files": files,
    }
    (out / "render_log.json").write_text(json.dumps(log, indent=1))
    return 0


def _load_png_float(bpy, path) -> np.ndarray:
    """(H, W, 4) float in [0, 1], row 0 at the top, the values stored in the 8-bit PNG."""
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        img.colorspace_settings.name = "Non-Color"  # raw stored values, no transform
        w, h = img.size
        px = np.empty(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(px)
    finally:
        bpy.data.images.remove(img)
    return px.reshape(h, w, 4)[::-1].astype(np.float64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Render a synthetic capture with Blender Cycles (runs in the Blender venv).")
    ap.add_argument("--scene", required=True, help="scene.npz (see module docstring)")
    ap.add_argument("--cameras", required=True, help="cameras.json (OpenCV convention)")
    ap.add_argument("--out", required=True, help="output folder (images/, masks/, render_log.json)")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--denoise", choices=["auto", "oidn", "off"], default="auto")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--look", default=None, help="look.json overriding DEFAULT_LOOK")
    args = ap.parse_args(argv)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    return _blender_main(args)


if __name__ == "__main__":
    sys.exit(main())
