"""Value clips for long bakes: a cache layer's time samples moved into several clip layers.

    bake/<motion>/cache.usdc              the anchor: every `over` and attribute spec of the bake
                                          (metadata such as normals' interpolation) without time
                                          samples, plus the clip metadata on /Avatar
    bake/<motion>/clips/cache.0000.usdc   frames [0, clip_frames] of the shot
    bake/<motion>/clips/cache.0001.usdc   frames [clip_frames, 2 clip_frames] ...
    bake/<motion>/clips/manifest.usda     the clipped attributes' declarations (UsdClipsAPI manifest)

Clips apply to /Avatar and everything under it (`primPath = /Avatar`); clip k is active from
its first frame on (`active`), and stage time maps to clip time one to one (`times`).
Consecutive clips share their seam frame (clip k also holds clip k+1's first sample), so each
clip covers its whole active interval on its own: a reader (or a check) that looks at one clip
needs nothing from the next one, and USD, which interpolates across seams by itself, resolves
the same values at every time, whole or fractional, as from the single-file cache (the tests
compare them). Each clip layer carries the layer conventions of `_layers.new_layer` with its
own start/end time codes, so it validates on its own.
"""
from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, Vt

from ._common import UsdInputError
from ._layers import new_layer, relative_asset_path, save_layer_atomically
from .layout import ROOT, ROOT_NAME

CLIP_FOLDER = "clips"
MANIFEST_NAME = "manifest.usda"
_CLIP_NAME = re.compile(r"^cache\.\d{4,}\.usdc$")


def clip_file_name(index: int) -> str:
    return f"cache.{index:04d}.usdc"


def clip_ranges(frame_count: int, clip_frames: int) -> list[tuple[int, int]]:
    """(first, last) frame indices of each clip, inclusive; clip k's last frame is clip k+1's
    first (the seam sample both hold)."""
    if clip_frames <= 0:
        raise UsdInputError(f"clip_frames: must be > 0, got {clip_frames}")
    if frame_count <= 1:
        return [(0, max(frame_count - 1, 0))]
    return [(first, min(first + clip_frames, frame_count - 1)) for first in range(0, frame_count - 1, clip_frames)]


def sampled_attribute_paths(layer: Sdf.Layer) -> list[Sdf.Path]:
    """Every attribute spec in `layer` that holds time samples, in namespace order."""
    found: list[Sdf.Path] = []

    def visit(path: Sdf.Path) -> None:
        if path.IsPropertyPath() and layer.GetAttributeAtPath(path) and layer.GetNumTimeSamplesForPath(path):
            found.append(path)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    return sorted(found)


def _clip_layer(source: Sdf.Layer, paths: list[Sdf.Path], time_codes: np.ndarray, provenance, fps: float) -> Sdf.Layer:
    clip = new_layer(ROOT_NAME, provenance, fps, (float(time_codes[0]), float(time_codes[-1])))
    with Sdf.ChangeBlock():
        for path in paths:
            attribute = source.GetAttributeAtPath(path)
            owner = Sdf.CreatePrimInLayer(clip, path.GetPrimPath())  # `over`s down to the prim
            Sdf.AttributeSpec(owner, path.name, attribute.typeName, attribute.variability, attribute.custom)
            for time_code in time_codes:
                # QueryTimeSample hands back the stored VtValue: no copy of the array data.
                clip.SetTimeSample(path, float(time_code), source.QueryTimeSample(path, float(time_code)))
    return clip


def remove_stale_clips(folder: Path, keep: set[str] = frozenset()) -> None:
    """A rebake into the same folder (fewer clips, or one file) must not leave old clip
    files behind: removes our clip layers (and the manifest, unless kept) not in `keep`."""
    if not folder.is_dir():
        return
    for entry in folder.iterdir():
        if (_CLIP_NAME.match(entry.name) or entry.name == MANIFEST_NAME) and entry.name not in keep:
            entry.unlink()
    if not any(folder.iterdir()):
        folder.rmdir()


def write_clips(
    layer: Sdf.Layer,
    anchor_path: Path,
    time_codes: np.ndarray,
    clip_frames: int,
    *,
    fps: float,
    provenance: Mapping | None = None,
) -> list[Path]:
    """Move every time sample of `layer` (a bake's complete cache layer, in memory) into clip
    layers beside `anchor_path`, then save what is left of `layer`, plus the UsdClipsAPI
    metadata on /Avatar, to `anchor_path`. Returns the clip layer paths (the manifest last)."""
    anchor_path = Path(anchor_path).resolve()
    paths = sampled_attribute_paths(layer)
    folder = anchor_path.parent / CLIP_FOLDER
    ranges = clip_ranges(len(time_codes), clip_frames)
    written: list[Path] = []
    clip_layers: list[Sdf.Layer] = []
    for index, (first, last) in enumerate(ranges):
        clip = _clip_layer(layer, paths, time_codes[first:last + 1], provenance, fps)
        written.append(save_layer_atomically(clip, folder / clip_file_name(index)))
        clip_layers.append(clip)
    remove_stale_clips(folder, {path.name for path in written} | {MANIFEST_NAME})

    generated = Usd.ClipsAPI.GenerateClipManifestFromLayers(clip_layers, ROOT)
    manifest = new_layer(ROOT_NAME, provenance, fps, file_format="usda")
    Sdf.CopySpec(generated, ROOT, manifest, ROOT)
    manifest_path = save_layer_atomically(manifest, folder / MANIFEST_NAME)

    with Sdf.ChangeBlock():
        for path in paths:  # the anchor keeps the specs (and their metadata), not the samples
            layer.GetAttributeAtPath(path).ClearInfo("timeSamples")

    def author_clip_metadata(stage: Usd.Stage) -> None:
        clips = Usd.ClipsAPI(stage.GetPrimAtPath(ROOT))
        clips.SetClipAssetPaths(Sdf.AssetPathArray([relative_asset_path(anchor_path, path) for path in written]))
        clips.SetClipPrimPath(str(ROOT))
        clips.SetClipActive(Vt.Vec2dArray([(float(time_codes[first]), float(index)) for index, (first, _) in enumerate(ranges)]))
        clips.SetClipTimes(Vt.Vec2dArray([(float(time_codes[0]),) * 2, (float(time_codes[-1]),) * 2]))
        clips.SetClipManifestAssetPath(relative_asset_path(anchor_path, manifest_path))

    # The clip metadata is authored through a stage on the anchor at its final folder, so its
    # relative asset paths resolve (an in-memory layer has no folder to resolve them against).
    save_layer_atomically(layer, anchor_path, edit=author_clip_metadata)
    return written + [manifest_path]
