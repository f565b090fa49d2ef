"""Small helpers shared by the writers: validation of input arrays, mesh topology, extents."""
from __future__ import annotations

import numpy as np
from pxr import Kind, Sdf, Usd, UsdGeom

from . import _vt
from .layout import ROOT


class UsdInputError(ValueError):
    """An array handed to a usd_io writer has the wrong shape or holds NaN/inf."""


def as_finite(name: str, values, dtype, shape_tail: tuple[int, ...] | None = None, ndim: int | None = None):
    array = np.asarray(values, dtype=dtype)
    if ndim is not None and array.ndim != ndim:
        raise UsdInputError(f"{name}: expected {ndim} dimensions, got shape {array.shape}")
    if shape_tail is not None and array.shape[array.ndim - len(shape_tail):] != shape_tail:
        raise UsdInputError(f"{name}: expected shape (..., {', '.join(map(str, shape_tail))}), got {array.shape}")
    # A finite sum proves every element finite (NaN and inf propagate) in one pass without
    # a boolean temporary; only a non-finite sum (or an overflow) pays for the exact count.
    if np.issubdtype(array.dtype, np.floating) and array.size and not np.isfinite(array.sum()):
        bad = int(np.count_nonzero(~np.isfinite(array)))
        if bad:
            raise UsdInputError(f"{name}: {bad} NaN/inf values")
    return array


def triangle_faces(name: str, faces, vertex_count: int) -> np.ndarray:
    faces = as_finite(name, faces, np.int32, shape_tail=(3,), ndim=2)
    if faces.size and (faces.min() < 0 or faces.max() >= vertex_count):
        raise UsdInputError(f"{name}: vertex index out of range [0, {vertex_count})")
    return faces


def _pairwise_reduce(points: np.ndarray, op) -> np.ndarray:
    """op-reduce (..., P, 3) over P by halving: every step is one vectorised op on
    contiguous blocks, several times faster than numpy's reduction over a middle axis
    whose inner axis has length 3 (which matters for 300-frame bakes)."""
    while points.shape[-2] > 1:
        half = points.shape[-2] // 2
        head = op(points[..., :half, :], points[..., half:2 * half, :])
        if points.shape[-2] % 2:
            head[..., :1, :] = op(head[..., :1, :], points[..., -1:, :])
        points = head
    return points[..., 0, :]


def _min_max_over_points(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-component (min, max) over the second-to-last axis of (..., P, 3) points."""
    return _pairwise_reduce(points, np.minimum), _pairwise_reduce(points, np.maximum)


def extent_of(points: np.ndarray) -> np.ndarray:
    """(2, 3) [min, max] of (P, 3) points."""
    low, high = _min_max_over_points(np.asarray(points, dtype=np.float32).reshape(-1, 3))
    return np.stack([low, high]).astype(np.float32)


def extents_per_frame(frames: np.ndarray) -> np.ndarray:
    """(N, P, 3) -> (N, 2, 3)."""
    low, high = _min_max_over_points(np.asarray(frames, dtype=np.float32))
    return np.stack([low, high], axis=1).astype(np.float32)


def define_root(stage: Usd.Stage) -> Usd.Prim:
    root = UsdGeom.Xform.Define(stage, ROOT).GetPrim()
    Usd.ModelAPI(root).SetKind(Kind.Tokens.component)
    return root


def over_root(stage: Usd.Stage) -> Usd.Prim:
    return stage.OverridePrim(ROOT)


def author_mesh_topology(mesh: UsdGeom.Mesh, points: np.ndarray, faces: np.ndarray) -> None:
    mesh.CreatePointsAttr(_vt.vec3f_array(points))
    mesh.CreateFaceVertexCountsAttr(_vt.int_array(np.full(len(faces), 3, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(_vt.int_array(faces.reshape(-1)))
    # Captured and simulated meshes are polygon soups of triangles, not subdivision cages.
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateExtentAttr(_vt.vec3f_array(extent_of(points)))


def author_uv(mesh: UsdGeom.Mesh, uv, vertex_count: int, faces: np.ndarray) -> None:
    """primvars:st, per vertex (V, 2) or per face corner (F*3, 2)."""
    if uv is None:
        return
    uv = as_finite("uv", uv, np.float32, shape_tail=(2,), ndim=2)
    if len(uv) == vertex_count:
        interpolation = UsdGeom.Tokens.vertex
    elif len(uv) == faces.size:
        interpolation = UsdGeom.Tokens.faceVarying
    else:
        raise UsdInputError(f"uv: {len(uv)} rows, expected {vertex_count} (per vertex) or {faces.size} (per corner)")
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
    primvar.Set(_vt.vec2f_array(uv))


def _incident_faces(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """(V, max valence) table of the faces around each vertex, padded with F (an extra
    all-zero face row), so accumulating face normals is a few dense gathers, not a scatter."""
    face_count = len(faces)
    corners = faces.reshape(-1)
    owner = np.repeat(np.arange(face_count), 3)
    order = np.argsort(corners, kind="stable")
    sorted_vertices = corners[order]
    valence = np.bincount(corners, minlength=vertex_count)
    first = np.concatenate([[0], np.cumsum(valence)[:-1]])
    rank = np.arange(len(corners)) - first[sorted_vertices]
    table = np.full((vertex_count, max(int(valence.max(initial=0)), 1)), face_count, np.int64)
    table[sorted_vertices, rank] = owner[order]
    return table


def vertex_normals(points: np.ndarray, faces: np.ndarray, frames_per_block: int = 32) -> np.ndarray:
    """Area-weighted unit vertex normals, (V, 3), or (N, V, 3) for (N, V, 3) points.

    Frames are processed in small blocks laid out component-major (3, V, frames) so each
    step is a contiguous row gather or elementwise op that stays in cache: a 300-frame,
    20k-vertex garment takes a fraction of a second instead of many (np.add.at)."""
    points = np.asarray(points, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int64)
    frames = points.reshape(-1, points.shape[-2], 3)
    frame_count, vertex_count = frames.shape[:2]
    incident = _incident_faces(faces, vertex_count)
    corner0, corner1, corner2 = faces[:, 0], faces[:, 1], faces[:, 2]
    normals = np.empty_like(frames)
    for start in range(0, frame_count, frames_per_block):
        block = np.ascontiguousarray(frames[start:start + frames_per_block].transpose(2, 1, 0))  # (3, V, n)
        edge1 = block[:, corner1] - block[:, corner0]  # (3, F, n)
        edge2 = block[:, corner2] - block[:, corner0]
        face_normals = np.zeros((3, len(faces) + 1, block.shape[2]), np.float32)  # last row: padding
        face_normals[0, :-1] = edge1[1] * edge2[2] - edge1[2] * edge2[1]
        face_normals[1, :-1] = edge1[2] * edge2[0] - edge1[0] * edge2[2]
        face_normals[2, :-1] = edge1[0] * edge2[1] - edge1[1] * edge2[0]
        accumulated = face_normals[:, incident[:, 0]]
        for column in range(1, incident.shape[1]):
            accumulated += face_normals[:, incident[:, column]]
        length = np.sqrt((accumulated * accumulated).sum(axis=0, keepdims=True))
        np.divide(accumulated, length, out=accumulated, where=length > 0)
        accumulated[:, (length[0] == 0).all(axis=-1)] = 0.0
        normals[start:start + frames_per_block] = accumulated.transpose(2, 1, 0)
    return normals.reshape(points.shape)


def set_time_samples(layer: Sdf.Layer, attribute_path: Sdf.Path, time_codes, values) -> None:
    """Author time samples straight into the layer (caller holds an Sdf.ChangeBlock)."""
    for time_code, value in zip(time_codes, values):
        layer.SetTimeSample(attribute_path, float(time_code), value)
