"""Shared reading helpers: open a stage from a path or take one, mesh topology to numpy."""
from __future__ import annotations

import os

import numpy as np
from pxr import Usd, UsdGeom


def open_stage(stage_or_path) -> Usd.Stage:
    """Accept a Usd.Stage or a path to any of our layers (composed with its sublayers)."""
    if isinstance(stage_or_path, Usd.Stage):
        return stage_or_path
    path = os.fspath(stage_or_path)
    if not os.path.exists(path):
        raise FileNotFoundError(path)
    stage = Usd.Stage.Open(path)
    if stage is None:
        raise OSError(f"USD could not open {path}")
    return stage


def time_codes_of(*attributes) -> np.ndarray:
    """Sorted union of the time samples of the given attributes."""
    times: set[float] = set()
    for attribute in attributes:
        times.update(attribute.GetTimeSamples())
    return np.array(sorted(times), dtype=np.float64)


def read_mesh_topology(mesh: UsdGeom.Mesh, time=Usd.TimeCode.Default()):
    """(points (V,3) float32, faces (F,3) int32, uv or None) of a triangle mesh."""
    points = np.asarray(mesh.GetPointsAttr().Get(time), dtype=np.float32)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int32)
    if counts.size and (counts != 3).any():
        raise ValueError(f"{mesh.GetPath()}: only triangle meshes are supported")
    faces = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int32).reshape(-1, 3)
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    uv = np.asarray(st.ComputeFlattened(), dtype=np.float32) if st and st.HasValue() else None
    return points, faces, uv
