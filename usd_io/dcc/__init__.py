"""Hand-off to DCC applications that read our USD only in part.

Blender 4.5's USD importer keeps the meshes, skeleton and time samples, but leaves the scene at
its own frame rate, imports the Gaussian splat prims as an empty and drops every
GarmentPhysicsAPI value. `blender_import` imports a shot with Blender's own importer (in
Blender's Python, a subprocess: bpy pins numpy<2) and adds what it drops, from the values read
here with USD: the stage's fps and frame range, one point cloud per splat prim with per-point
position, scale, rotation, opacity and colour attributes, and the physics values as custom
properties of the garment object. `blender_shot.py` beside this file is the Blender side.
"""
from __future__ import annotations

import json
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

BLENDER_SCRIPT = Path(__file__).resolve().parent / "blender_shot.py"
SH_C0 = 0.28209479177387814   # the degree-0 spherical harmonic: colour = 0.5 + SH_C0 * dc


class BlenderImportError(RuntimeError):
    pass


def default_blender_python() -> Path:
    """AVATARBAKE_BLENDER_PYTHON, else the repository's .venv-blender (make blender-venv)."""
    if os.environ.get("AVATARBAKE_BLENDER_PYTHON"):
        return Path(os.environ["AVATARBAKE_BLENDER_PYTHON"])
    return Path(__file__).resolve().parents[2] / ".venv-blender" / "bin" / "python"


def shot_sidecar(shot: Path, folder: Path) -> dict:
    """What the Blender side needs beyond the USD file: timing, splats at the first time code
    (folder/splats_<part>.npz) and the composed physics values."""
    from pxr import Usd

    import usd_io

    stage = Usd.Stage.Open(str(shot))
    if stage is None:
        raise BlenderImportError(f"{shot}: not a USD stage")
    start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
    meta = {"fps": stage.GetTimeCodesPerSecond(), "start": start, "end": end, "splats": {}, "physics": {}}
    time = Usd.TimeCode(start) if stage.HasAuthoredTimeCodeRange() else Usd.TimeCode.Default()
    for part, splats in usd_io.read_gaussians(stage, time).items():
        dc = np.asarray(splats.sh_coefficients, np.float64)[:, 0, :]
        np.savez(folder / f"splats_{part}.npz", positions=np.asarray(splats.positions, np.float32),
                 scales=np.asarray(splats.scales, np.float32),
                 rotations=np.asarray(splats.orientations, np.float32),           # (w, x, y, z)
                 opacities=np.asarray(splats.opacities, np.float32),
                 colors=np.clip(0.5 + SH_C0 * dc, 0.0, 1.0).astype(np.float32))
        meta["splats"][part] = int(len(splats.positions))
    try:
        meta["physics"] = {f"garmentPhysics:{k}": float(v) for k, v in usd_io.read_garment_physics(stage).items()}
    except (usd_io.UsdInputError, usd_io.SchemaPluginError):
        meta["physics"] = {}
    (folder / "shot.json").write_text(json.dumps(meta, indent=1))
    return meta


def blender_import(shot: Path, blend: Path, blender_python: Path | None = None, timeout_s: float = 600) -> dict:
    """Import ``shot`` into a new .blend at ``blend``. Returns the Blender side's report."""
    python = Path(blender_python or default_blender_python())
    if not python.exists():
        raise BlenderImportError(f"{python}: no Blender Python (bpy 4.5); run `make blender-venv` or set "
                                 f"AVATARBAKE_BLENDER_PYTHON")
    blend = Path(blend).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        meta = shot_sidecar(Path(shot), Path(tmp))
        partial = blend.with_name(f".{blend.name}.tmp-{os.getpid()}.blend")
        # Blender's Python has its own numpy (<2): nothing of this environment's may leak in
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        proc = subprocess.run([str(python), str(BLENDER_SCRIPT), "--usd", str(Path(shot).resolve()), "--sidecar", tmp,
                               "--blend", str(partial)], capture_output=True, text=True, timeout=timeout_s, env=env)
        report_path = Path(tmp) / "report.json"
        if proc.returncode != 0 or not report_path.exists():
            partial.unlink(missing_ok=True)
            raise BlenderImportError(f"Blender import of {shot} failed (exit {proc.returncode}):\n"
                                     + (proc.stderr or proc.stdout)[-2000:])
        report = json.loads(report_path.read_text())
    os.replace(partial, blend)
    return dict(report, sidecar=meta, blend=str(blend))
