"""Layer conventions shared by every writer, and the atomic save.

Every layer avatarbake writes has: upAxis Y, metersPerUnit 1, a defaultPrim,
timeCodesPerSecond / framesPerSecond (the capture fps), start/end time codes when it holds
animation, and the caller's provenance dict in customLayerData["avatarbake"].

Writers build the layer in memory and export it to a temporary file next to the target,
then rename it over the target: a crash never leaves a half-written layer that a later
stage (or the content-addressed cache) would take for a finished one.
"""
from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

from pxr import Sdf, Usd, UsdGeom, Vt

PROVENANCE_KEY = "avatarbake"


def _usd_value(value):
    """Turn a provenance value into something a VtDictionary can hold."""
    if isinstance(value, Mapping):
        return {str(k): _usd_value(v) for k, v in value.items() if v is not None}
    if isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, list | tuple):
        if all(isinstance(v, str) for v in value):
            return Vt.StringArray(list(value))
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return Vt.DoubleArray([float(v) for v in value])
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return _usd_value(value.tolist())
    # Anything else is kept readable rather than dropped.
    return json.dumps(value, default=str, sort_keys=True)


def new_layer(
    default_prim: str,
    provenance: Mapping | None,
    fps: float,
    frame_range: tuple[float, float] | None = None,
    file_format: str = "usdc",
) -> Sdf.Layer:
    """An anonymous layer carrying our layer conventions. `frame_range` = (start, end) time
    codes, inclusive, for layers with animation."""
    layer = Sdf.Layer.CreateAnonymous(f"avatarbake.{file_format}")
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
    layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
    layer.timeCodesPerSecond = float(fps)
    layer.framesPerSecond = float(fps)
    if frame_range is not None:
        layer.startTimeCode = float(frame_range[0])
        layer.endTimeCode = float(frame_range[1])
    layer.customLayerData = {PROVENANCE_KEY: _usd_value(dict(provenance or {}))}
    # defaultPrim names the root prim the writer defines next; set it here so none forgets.
    layer.defaultPrim = default_prim
    return layer


def new_stage(
    default_prim: str,
    provenance: Mapping | None,
    fps: float,
    frame_range: tuple[float, float] | None = None,
    file_format: str = "usdc",
) -> Usd.Stage:
    """An in-memory stage whose root layer is `new_layer(...)` (for Usd schema APIs)."""
    # The stage holds its root layer for as long as the stage lives.
    return Usd.Stage.Open(new_layer(default_prim, provenance, fps, frame_range, file_format))


def save_layer_atomically(layer: Sdf.Layer, path: str | os.PathLike, edit=None) -> Path:
    """Export `layer` to `path` through a temporary file in the same folder + rename.

    edit(stage): optional last authoring step, done on a stage opened on the temporary file
    (for opinions whose relative asset paths must resolve next to the target, e.g. value
    clips); `layer` itself is left as it was."""
    target = Path(path).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    # Keep the real extension last: USD picks the file format (usda/usdc) from it.
    temporary = target.with_name(f".{target.stem}.tmp{os.getpid()}{target.suffix}")
    try:
        if edit is None:
            if not layer.Export(str(temporary)):
                raise OSError(f"USD could not write {temporary}")
        else:
            staged = Sdf.Layer.CreateNew(str(temporary))
            if staged is None:
                raise OSError(f"USD could not create {temporary}")
            staged.TransferContent(layer)
            edit(Usd.Stage.Open(staged))
            if not staged.Save():
                raise OSError(f"USD could not write {temporary}")
            del staged
        os.replace(temporary, target)
    finally:
        if temporary.exists():
            temporary.unlink()
    # A layer already open at this path (an earlier read in this process) would otherwise
    # keep serving the old content from USD's layer registry.
    already_open = Sdf.Layer.Find(str(target))
    if already_open is not None:
        already_open.Reload(force=True)
    return target


def save_stage_atomically(stage: Usd.Stage, path: str | os.PathLike) -> Path:
    return save_layer_atomically(stage.GetRootLayer(), path)


def relative_asset_path(from_layer_path: str | os.PathLike, to_path: str | os.PathLike) -> str:
    """Asset path of `to_path` relative to the folder of `from_layer_path`, './'-anchored
    so USD resolves it next to the referencing layer (not via a search path)."""
    relative = os.path.relpath(Path(to_path).resolve(), Path(from_layer_path).resolve().parent)
    relative = Path(relative).as_posix()
    return relative if relative.startswith("../") else f"./{relative}"
