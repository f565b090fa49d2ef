"""asset.usda (composition of the per-stage layers) and bakes (bake/<motion>/cache.usdc +
shot.usda).

Composition is by sublayering: every layer shares the /Avatar namespace (layout.py), so a
stronger layer's opinion (physics.usda's fitted values, a bake's time samples, a user's
overrides layer) overrides a weaker one's without any stage editing another's file.

    asset.usda  subLayers = [overrides (the user's, when there is one), physics.usda,
                             gaussians.usdc, garment.usdc, body.usdc]
    shot.usda   subLayers = [cache.usdc, ../../asset.usda]
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdVol

from . import _vt
from ._common import UsdInputError, as_finite, extents_per_frame, over_root, vertex_normals
from ._layers import new_layer, new_stage, relative_asset_path, save_layer_atomically
from .clips import CLIP_FOLDER, remove_stale_clips, write_clips
from .layout import ANIMATION, BODY_MESH, GARMENT, ROOT_NAME, SPLAT_PRIM
from .splats import splat_extent


def write_asset(
    path: str | os.PathLike,
    *,
    body_path: str | os.PathLike,
    garment_path: str | os.PathLike,
    gaussians_path: str | os.PathLike | None = None,
    physics_path: str | os.PathLike | None = None,
    overrides_path: str | os.PathLike | None = None,
    fps: float,
    provenance: Mapping | None = None,
    frame_range: tuple[float, float] | None = None,
) -> Path:
    """Write asset.usda sublayering (strongest first) the user's overrides, physics, gaussians,
    garment, body.

    Paths are stored relative to asset.usda, so the asset folder can be moved as a whole.
    frame_range: the body animation's (start, end) time codes, if the asset should play it.
    """
    # A bare layer, no stage: a stage would try (and fail) to compose the relative
    # sublayer paths against an in-memory layer that has no folder yet.
    layer = new_layer(ROOT_NAME, provenance, fps, frame_range, file_format="usda")
    layers = [overrides_path, physics_path, gaussians_path, garment_path, body_path]
    layer.subLayerPaths = [relative_asset_path(path, p) for p in layers if p is not None]
    return save_layer_atomically(layer, path)


@dataclass
class SplatFrames:
    """Per-frame splat state for a bake: (N,S,3) positions, (N,S,4) (w,x,y,z), (N,S,3) scales."""

    positions: np.ndarray
    orientations: np.ndarray
    scales: np.ndarray


def _author_skinned_extents_for_motion(cache_layer: Sdf.Layer, asset_path: Path, time_codes: np.ndarray) -> None:
    """Skinned extents of SkelRoot/Skeleton for the new motion: compose the cache over the
    asset in memory, skin with UsdSkel, author the boxes into the cache layer."""
    from .body import author_skinned_extents

    composed = Sdf.Layer.CreateAnonymous(".usda")
    composed.subLayerPaths = [cache_layer.identifier, str(asset_path)]
    author_skinned_extents(Usd.Stage.Open(composed), time_codes, layer=cache_layer)


def write_bake(
    bake_dir: str | os.PathLike,
    *,
    asset_path: str | os.PathLike,
    fps: float,
    garment_points,
    garment_velocities=None,
    garment_normals=None,
    garment_faces=None,
    splats: Mapping[str, SplatFrames] | None = None,
    body_joint_local_transforms=None,
    body_vertices=None,
    start_time_code: float = 0.0,
    provenance: Mapping | None = None,
    clip_frames: int = 0,
) -> tuple[Path, Path]:
    """Write bake_dir/cache.usdc and bake_dir/shot.usda; returns (cache, shot).

    garment_points (N,V,3): frame i at time code start_time_code + i.
    garment_velocities (N,V,3) m/s: finite differences of the points if omitted.
    garment_normals (N,V,3): computed from garment_faces (read from the asset if omitted).
    splats: {"garment": SplatFrames, "body": SplatFrames} per-frame Gaussians.
    body_joint_local_transforms (N,J,4,4): the motion's skeleton animation (rig bodies);
    body_vertices (N,Vb,3): the motion's body mesh (per-frame-mesh bodies).
    clip_frames: 0 writes every time sample into cache.usdc; > 0, for a shot longer than
    that, moves the samples into value clips of clip_frames frames each
    (bake_dir/clips/cache.NNNN.usdc + manifest.usda, see clips.py) and leaves cache.usdc as
    the clips' anchor. The shot resolves the same values either way.
    """
    bake_dir = Path(bake_dir)
    asset_path = Path(asset_path).resolve()
    if not isinstance(clip_frames, int | np.integer) or clip_frames < 0:
        raise UsdInputError(f"clip_frames: must be an int >= 0, got {clip_frames!r}")
    points = as_finite("garment_points", garment_points, np.float32, (3,), ndim=3)
    frame_count, vertex_count = points.shape[:2]
    if frame_count == 0:
        raise UsdInputError("garment_points: no frames")
    time_codes = start_time_code + np.arange(frame_count, dtype=np.float64)
    seconds_per_frame = 1.0 / float(fps)
    if garment_velocities is None:
        # Central differences inside, one-sided at the ends; metres per second.
        velocities = np.gradient(points, seconds_per_frame, axis=0).astype(np.float32) if frame_count > 1 else np.zeros_like(points)
    else:
        velocities = as_finite("garment_velocities", garment_velocities, np.float32, (frame_count, vertex_count, 3), ndim=3)
    if garment_normals is None:
        if garment_faces is None:
            from .garment import read_garment

            garment_faces = read_garment(asset_path).faces
        normals = vertex_normals(points, np.asarray(garment_faces, np.int64))
    else:
        normals = as_finite("garment_normals", garment_normals, np.float32, (frame_count, vertex_count, 3), ndim=3)

    cache_path = bake_dir / "cache.usdc"
    shot_path = bake_dir / "shot.usda"
    frame_range = (time_codes[0], time_codes[-1])
    stage = new_stage(ROOT_NAME, provenance, fps, frame_range)
    layer = stage.GetRootLayer()
    over_root(stage)

    # Declare typed attribute specs through the schemas, then write the bulk samples
    # straight into the layer under one change block (no per-sample notices/recomposition).
    garment_mesh = UsdGeom.Mesh(stage.OverridePrim(GARMENT))
    sampled: list[tuple[Sdf.Path, object]] = [
        (garment_mesh.CreatePointsAttr().GetPath(), (_vt.vec3f_array(frame) for frame in points)),
        (garment_mesh.CreateNormalsAttr().GetPath(), (_vt.vec3f_array(frame) for frame in normals)),
        (garment_mesh.CreateVelocitiesAttr().GetPath(), (_vt.vec3f_array(frame) for frame in velocities)),
        (garment_mesh.CreateExtentAttr().GetPath(), (_vt.vec3f_array(box) for box in extents_per_frame(points))),
    ]
    garment_mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)

    for name, frames in (splats or {}).items():
        if name not in SPLAT_PRIM:
            raise UsdInputError(f"splats: unknown set {name!r}; expected {sorted(SPLAT_PRIM)}")
        positions = as_finite(f"splats[{name}].positions", frames.positions, np.float32, (3,), ndim=3)
        splat_count = positions.shape[1]
        orientations = as_finite(f"splats[{name}].orientations", frames.orientations, np.float32, (splat_count, 4), ndim=3)
        scales = as_finite(f"splats[{name}].scales", frames.scales, np.float32, (splat_count, 3), ndim=3)
        for label, array in (("positions", positions), ("orientations", orientations), ("scales", scales)):
            if len(array) != frame_count:
                raise UsdInputError(f"splats[{name}].{label}: {len(array)} frames, garment has {frame_count}")
        field = UsdVol.ParticleField3DGaussianSplat(stage.OverridePrim(SPLAT_PRIM[name]))
        sampled += [
            (field.CreatePositionsAttr().GetPath(), (_vt.vec3f_array(frame) for frame in positions)),
            (field.CreateOrientationsAttr().GetPath(), (_vt.quatf_array(frame) for frame in orientations)),
            (field.CreateScalesAttr().GetPath(), (_vt.vec3f_array(frame) for frame in scales)),
            (field.CreateExtentAttr().GetPath(), (_vt.vec3f_array(box) for box in splat_extent(positions, scales))),
        ]

    if body_vertices is not None:
        body_frames = as_finite("body_vertices", body_vertices, np.float32, (3,), ndim=3)
        if len(body_frames) != frame_count:
            raise UsdInputError(f"body_vertices: {len(body_frames)} frames, garment has {frame_count}")
        body_mesh = UsdGeom.Mesh(stage.OverridePrim(BODY_MESH))
        sampled += [
            (body_mesh.CreatePointsAttr().GetPath(), (_vt.vec3f_array(frame) for frame in body_frames)),
            (body_mesh.CreateExtentAttr().GetPath(), (_vt.vec3f_array(box) for box in extents_per_frame(body_frames))),
        ]

    with Sdf.ChangeBlock():
        for attribute_path, values in sampled:
            for time_code, value in zip(time_codes, values):
                layer.SetTimeSample(attribute_path, float(time_code), value)

    if body_joint_local_transforms is not None:
        local = as_finite("body_joint_local_transforms", body_joint_local_transforms, np.float64, (4, 4), ndim=4)
        if len(local) != frame_count:
            raise UsdInputError(f"body_joint_local_transforms: {len(local)} frames, garment has {frame_count}")
        animation = UsdSkel.Animation(stage.OverridePrim(ANIMATION))
        # Declare the typed specs first: on an untyped `over`, SetTransforms alone would
        # author attributes without a value type.
        animation.CreateTranslationsAttr()
        animation.CreateRotationsAttr()
        animation.CreateScalesAttr()
        for time_code, transforms in zip(time_codes, local):
            if not animation.SetTransforms(_vt.matrix4d_array(transforms), Usd.TimeCode(float(time_code))):
                raise UsdInputError(f"body_joint_local_transforms at {time_code}: not decomposable into T/R/S")
        _author_skinned_extents_for_motion(layer, asset_path, time_codes)

    if clip_frames and frame_count > clip_frames:
        write_clips(layer, cache_path, time_codes, int(clip_frames), fps=fps, provenance=provenance)
    else:
        remove_stale_clips(bake_dir / CLIP_FOLDER)
        save_layer_atomically(layer, cache_path)
    shot = new_layer(ROOT_NAME, provenance, fps, frame_range, file_format="usda")
    shot.subLayerPaths = [relative_asset_path(shot_path, cache_path), relative_asset_path(shot_path, asset_path)]
    save_layer_atomically(shot, shot_path)
    return cache_path.resolve(), shot_path.resolve()


@dataclass
class BakedGarment:
    time_codes: np.ndarray  # (N,)
    points: np.ndarray  # (N,V,3)
    normals: np.ndarray | None
    velocities: np.ndarray | None


def read_baked_garment(stage_or_path) -> BakedGarment:
    """Time-sampled garment points/normals/velocities of a shot (or cache) as numpy."""
    from .readers import open_stage, time_codes_of

    stage = open_stage(stage_or_path)
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath(GARMENT))
    times = time_codes_of(mesh.GetPointsAttr())

    def stack(attribute):
        if attribute.GetNumTimeSamples() == 0:
            return None
        return np.stack([np.asarray(attribute.Get(float(t)), np.float32) for t in times])

    return BakedGarment(times, stack(mesh.GetPointsAttr()), stack(mesh.GetNormalsAttr()), stack(mesh.GetVelocitiesAttr()))


def read_baked_splats(stage_or_path) -> dict[str, tuple[np.ndarray, SplatFrames]]:
    """{"body"/"garment": (time codes (N,), SplatFrames)} for the splat prims whose positions
    are time-sampled in a shot (or cache): composed values, value clips included."""
    from ._vt import quatf_to_numpy
    from .readers import open_stage, time_codes_of

    stage = open_stage(stage_or_path)
    found = {}
    for name, prim_path in SPLAT_PRIM.items():
        field = UsdVol.ParticleField3DGaussianSplat(stage.GetPrimAtPath(prim_path))
        if not field or field.GetPositionsAttr().GetNumTimeSamples() == 0:
            continue
        times = time_codes_of(field.GetPositionsAttr())
        found[name] = (times, SplatFrames(
            positions=np.stack([np.asarray(field.GetPositionsAttr().Get(float(t)), np.float32) for t in times]),
            orientations=np.stack([quatf_to_numpy(field.GetOrientationsAttr().Get(float(t))) for t in times]),
            scales=np.stack([np.asarray(field.GetScalesAttr().Get(float(t)), np.float32) for t in times])))
    return found
