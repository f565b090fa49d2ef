"""body.usdc: a UsdSkel rig (SkelRoot / Skeleton / SkelAnimation + skinned Mesh), or a Mesh
with time-sampled points when the capture has only per-frame body meshes.

Matrix convention of every numpy 4x4 here: column vectors, x' = M @ x, translation in
M[:3, 3] (what numpy code naturally writes). USD's row-vector matrices are the transpose;
the conversion happens in `_vt`.
"""
from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from . import _vt
from ._common import (
    UsdInputError,
    as_finite,
    author_mesh_topology,
    author_uv,
    define_root,
    extent_of,
    extents_per_frame,
    set_time_samples,
    triangle_faces,
)
from ._layers import new_stage, save_stage_atomically
from .layout import ANIMATION, BODY, BODY_MESH, ROOT_NAME, SKELETON


def joint_paths(joint_names: Sequence[str], parents: Sequence[int]) -> list[str]:
    """UsdSkel joint tokens ("Hips/Spine/Chest") from names and parent indices (-1 = root).

    UsdSkel needs every parent listed before its children; we refuse other orders rather
    than silently reorder (the skin indices refer to this order)."""
    tokens: list[str] = []
    used: set[str] = set()
    for index, (name, parent) in enumerate(zip(joint_names, parents)):
        parent = int(parent)
        if parent >= index:
            raise UsdInputError(f"joint {index} ({name!r}): parent {parent} must come before it")
        element = Tf.MakeValidIdentifier(str(name)) or f"joint{index}"
        token = element if parent < 0 else f"{tokens[parent]}/{element}"
        if token in used:  # sibling name clash after sanitising: keep paths unique
            token = f"{token}_{index}"
        used.add(token)
        tokens.append(token)
    return tokens


def _local_from_world(world: np.ndarray, parents: np.ndarray) -> np.ndarray:
    local = world.copy()
    for joint, parent in enumerate(parents):
        if parent >= 0:
            local[joint] = np.linalg.inv(world[parent]) @ world[joint]
    return local


def author_skinned_extents(stage: Usd.Stage, time_codes, layer: Sdf.Layer | None = None) -> None:
    """Time-sampled extents of SkelRoot (skinned body mesh) and Skeleton (joint positions),
    from UsdSkel's own skinning so renderers' bounds match what they draw.

    UsdGeom.Boundable.ComputeExtentFromPlugins on a SkelRoot pads joint positions by an
    estimate and can miss skinned points, so we skin the mesh and take its box instead.
    `layer`: where to author (default: the stage's edit target)."""
    root = UsdSkel.Root(stage.GetPrimAtPath(BODY))
    skeleton = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON))
    mesh_prim = stage.GetPrimAtPath(BODY_MESH)
    if not (root and skeleton and mesh_prim):
        return
    cache = UsdSkel.Cache()
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel_query = cache.GetSkelQuery(skeleton)
    skinning_query = cache.GetSkinningQuery(mesh_prim)
    points_attr = UsdGeom.Mesh(mesh_prim).GetPointsAttr()
    body_boxes, joint_boxes = [], []
    for time_code in time_codes:
        time = Usd.TimeCode(float(time_code))
        points = points_attr.Get(time)
        if not skinning_query.ComputeSkinnedPoints(skel_query.ComputeSkinningTransforms(time), points, time):
            raise RuntimeError(f"UsdSkel could not skin {BODY_MESH} at time {time_code}")
        body_boxes.append(extent_of(np.asarray(points)))
        joints = _vt.matrices_to_numpy(skel_query.ComputeJointSkelTransforms(time))[:, :3, 3]
        joint_boxes.append(extent_of(joints))
    if layer is not None:
        stage.SetEditTarget(Usd.EditTarget(layer))
    target = stage.GetEditTarget().GetLayer()
    root_extent = root.CreateExtentAttr().GetPath()
    skeleton_extent = skeleton.CreateExtentAttr().GetPath()
    with Sdf.ChangeBlock():
        set_time_samples(target, root_extent, time_codes, (_vt.vec3f_array(box) for box in body_boxes))
        set_time_samples(target, skeleton_extent, time_codes, (_vt.vec3f_array(box) for box in joint_boxes))


def write_body_rig(
    path: str | os.PathLike,
    *,
    rest_vertices,
    faces,
    joint_names: Sequence[str],
    parents: Sequence[int],
    bind_transforms,
    skin_indices,
    skin_weights,
    joint_local_transforms,
    fps: float,
    provenance: Mapping | None = None,
    uv=None,
    start_time_code: float = 0.0,
) -> Path:
    """Write body.usdc as a UsdSkel rig.

    rest_vertices (V,3) world-space bind pose, metres; faces (F,3) triangles;
    joint_names (J,), parents (J,) with -1 for roots and parents before children;
    bind_transforms (J,4,4) joint world transforms in the bind pose;
    skin_indices / skin_weights (V,K) (weights are normalised per vertex here);
    joint_local_transforms (N,J,4,4) per-frame joint transforms relative to the parent
    (world for roots), frame i at time code start_time_code + i; fps = timeCodesPerSecond;
    uv (V,2) or (F*3,2) optional.
    """
    rest_vertices = as_finite("rest_vertices", rest_vertices, np.float32, (3,), ndim=2)
    faces = triangle_faces("faces", faces, len(rest_vertices))
    parents_array = np.asarray(parents, dtype=np.int32)
    joint_count = len(parents_array)
    if len(joint_names) != joint_count:
        raise UsdInputError(f"joint_names has {len(joint_names)} entries, parents {joint_count}")
    bind_world = as_finite("bind_transforms", bind_transforms, np.float64, (joint_count, 4, 4), ndim=3)
    local_frames = as_finite("joint_local_transforms", joint_local_transforms, np.float64, (joint_count, 4, 4), ndim=4)
    skin_indices = as_finite("skin_indices", skin_indices, np.int32, ndim=2)
    skin_weights = as_finite("skin_weights", skin_weights, np.float32, ndim=2)
    if skin_indices.shape != skin_weights.shape or len(skin_indices) != len(rest_vertices):
        raise UsdInputError(
            f"skin_indices {skin_indices.shape} and skin_weights {skin_weights.shape} must both be (V={len(rest_vertices)}, K)"
        )
    if skin_indices.min() < 0 or skin_indices.max() >= joint_count:
        raise UsdInputError(f"skin_indices: joint index out of range [0, {joint_count})")
    if (skin_weights < 0).any():
        raise UsdInputError("skin_weights: negative weights")
    weight_sums = skin_weights.sum(axis=1, keepdims=True)
    if (weight_sums <= 0).any():
        raise UsdInputError("skin_weights: a vertex has no influence (all weights zero)")
    skin_weights = skin_weights / weight_sums
    influences_per_vertex = skin_indices.shape[1]

    frame_count = len(local_frames)
    time_codes = start_time_code + np.arange(frame_count, dtype=np.float64)
    stage = new_stage(ROOT_NAME, provenance, fps, (time_codes[0], time_codes[-1]))
    define_root(stage)
    UsdSkel.Root.Define(stage, BODY)

    tokens = joint_paths(joint_names, parents_array)
    skeleton = UsdSkel.Skeleton.Define(stage, SKELETON)
    skeleton.CreateJointsAttr(Vt.TokenArray(tokens))
    skeleton.CreateJointNamesAttr(Vt.TokenArray([str(name) for name in joint_names]))
    skeleton.CreateBindTransformsAttr(_vt.matrix4d_array(bind_world))
    skeleton.CreateRestTransformsAttr(_vt.matrix4d_array(_local_from_world(bind_world, parents_array)))

    animation = UsdSkel.Animation.Define(stage, ANIMATION)
    animation.CreateJointsAttr(Vt.TokenArray(tokens))
    for time_code, local in zip(time_codes, local_frames):
        if not animation.SetTransforms(_vt.matrix4d_array(local), Usd.TimeCode(float(time_code))):
            raise UsdInputError(f"joint_local_transforms at time {time_code}: not decomposable into T/R/S")
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets([ANIMATION])

    mesh = UsdGeom.Mesh.Define(stage, BODY_MESH)
    author_mesh_topology(mesh, rest_vertices, faces)
    author_uv(mesh, uv, len(rest_vertices), faces)
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([SKELETON])
    # Rest vertices are already in world space, in the same space as bindTransforms.
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))
    binding.CreateJointIndicesPrimvar(False, influences_per_vertex).Set(_vt.int_array(skin_indices.reshape(-1)))
    binding.CreateJointWeightsPrimvar(False, influences_per_vertex).Set(_vt.float_array(skin_weights.reshape(-1)))

    author_skinned_extents(stage, time_codes)
    return save_stage_atomically(stage, path)


def write_body_mesh_sequence(
    path: str | os.PathLike,
    *,
    vertices,
    faces,
    fps: float,
    provenance: Mapping | None = None,
    uv=None,
    start_time_code: float = 0.0,
) -> Path:
    """Write body.usdc as a Mesh with time-sampled points (capture without a rig).

    vertices (N,V,3) per-frame positions with one topology, frame i at start_time_code + i.
    The rest (default) value of points is frame 0, so the layer is usable without time.
    """
    frames = as_finite("vertices", vertices, np.float32, (3,), ndim=3)
    faces = triangle_faces("faces", faces, frames.shape[1])
    if len(frames) == 0:
        raise UsdInputError("vertices: no frames")
    time_codes = start_time_code + np.arange(len(frames), dtype=np.float64)
    animated = len(frames) > 1  # one frame is a static body: no samples, no time range
    stage = new_stage(ROOT_NAME, provenance, fps, (time_codes[0], time_codes[-1]) if animated else None)
    define_root(stage)
    UsdGeom.Xform.Define(stage, BODY)
    mesh = UsdGeom.Mesh.Define(stage, BODY_MESH)
    author_mesh_topology(mesh, frames[0], faces)
    author_uv(mesh, uv, frames.shape[1], faces)
    if not animated:
        return save_stage_atomically(stage, path)
    layer = stage.GetRootLayer()
    points_path = mesh.GetPointsAttr().GetPath()
    extent_path = mesh.GetExtentAttr().GetPath()
    with Sdf.ChangeBlock():
        set_time_samples(layer, points_path, time_codes, (_vt.vec3f_array(frame) for frame in frames))
        set_time_samples(layer, extent_path, time_codes, (_vt.vec3f_array(e) for e in extents_per_frame(frames)))
    return save_stage_atomically(stage, path)


@dataclass
class BodyRig:
    """What read_body returns. Rig fields are None for a per-frame mesh body."""

    rest_vertices: np.ndarray  # (V,3) float32 (points' default value)
    faces: np.ndarray  # (F,3) int32
    uv: np.ndarray | None
    fps: float
    time_codes: np.ndarray  # (N,) of the animation (joint or point samples)
    joint_names: list[str] | None = None
    parents: np.ndarray | None = None  # (J,) int32
    bind_transforms: np.ndarray | None = None  # (J,4,4) column-vector convention
    skin_indices: np.ndarray | None = None  # (V,K)
    skin_weights: np.ndarray | None = None  # (V,K)
    joint_local_transforms: np.ndarray | None = None  # (N,J,4,4)
    vertices: np.ndarray | None = None  # (N,V,3) for a per-frame mesh body

    @property
    def is_skinned(self) -> bool:
        return self.skin_indices is not None


def read_body(stage_or_path) -> BodyRig:
    """Read the body from body.usdc, asset.usda or a shot (composed: strongest opinion wins)."""
    from .readers import open_stage, read_mesh_topology, time_codes_of

    stage = open_stage(stage_or_path)
    mesh_prim = stage.GetPrimAtPath(BODY_MESH)
    if not mesh_prim:
        raise LookupError(f"{stage.GetRootLayer().identifier}: no body mesh at {BODY_MESH}")
    points, faces, uv = read_mesh_topology(UsdGeom.Mesh(mesh_prim))
    fps = stage.GetTimeCodesPerSecond()
    skeleton_prim = stage.GetPrimAtPath(SKELETON)
    if not skeleton_prim:
        mesh = UsdGeom.Mesh(mesh_prim)
        times = time_codes_of(mesh.GetPointsAttr())
        vertices = np.stack([np.asarray(mesh.GetPointsAttr().Get(t), np.float32) for t in times]) if len(times) else points[None]
        return BodyRig(points, faces, uv, fps, times, vertices=vertices)

    skeleton = UsdSkel.Skeleton(skeleton_prim)
    topology = UsdSkel.Topology(skeleton.GetJointsAttr().Get())
    names_attr = skeleton.GetJointNamesAttr()
    names = list(names_attr.Get()) if names_attr.HasAuthoredValue() else [t.split("/")[-1] for t in skeleton.GetJointsAttr().Get()]
    binding = UsdSkel.BindingAPI(mesh_prim)
    indices_primvar, weights_primvar = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
    element_size = indices_primvar.GetElementSize()
    skin_indices = np.asarray(indices_primvar.Get(), np.int32).reshape(-1, element_size)
    skin_weights = np.asarray(weights_primvar.Get(), np.float32).reshape(-1, element_size)

    skel_cache = UsdSkel.Cache()
    skel_query = skel_cache.GetSkelQuery(skeleton)
    animation_query = skel_query.GetAnimQuery()
    times = time_codes_of(*animation_query.GetPrim().GetAttributes()) if animation_query else np.zeros(0)
    locals_per_frame = np.stack(
        [_vt.matrices_to_numpy(skel_query.ComputeJointLocalTransforms(Usd.TimeCode(float(t)))) for t in times]
    ) if len(times) else None
    return BodyRig(
        rest_vertices=points,
        faces=faces,
        uv=uv,
        fps=fps,
        time_codes=times,
        joint_names=[str(n) for n in names],
        parents=np.asarray(topology.GetParentIndices(), np.int32),
        bind_transforms=_vt.matrices_to_numpy(skeleton.GetBindTransformsAttr().Get()),
        skin_indices=skin_indices,
        skin_weights=skin_weights,
        joint_local_transforms=locals_per_frame,
    )
