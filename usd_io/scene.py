"""Scene colliders from USD: every UsdGeom.Mesh of a scene file (a chair, a floor, a door frame),
in world space, metres, Y up, triangulated, sampled at the simulation's frame times.

The solver gets them as numpy arrays (solver and usd_io never import each other); the simulate
stage appends them to the body's collider (solver.mpm.scene.append_colliders).
"""
from __future__ import annotations

import dataclasses
import os

import numpy as np
from pxr import Usd, UsdGeom


class SceneColliderError(ValueError):
    """A scene file cannot be used as a collider; the message names the file and the problem."""


@dataclasses.dataclass
class SceneColliders:
    points: np.ndarray  # (N, Vs, 3) world-space points [m], Y up, one row per requested time
    faces: np.ndarray  # (Fs, 3) int32 triangles into the points, counter-clockwise = outward
    prims: list  # mesh prim paths, in the order their points/faces are stored
    point_ranges: list  # [(start, stop)] per prim into the points axis
    face_ranges: list  # [(start, stop)] per prim into the faces axis
    time_codes: np.ndarray  # (N,) the time codes sampled (nan: the earliest time, none requested)
    animated: bool  # some mesh's points or transform differ between the sampled times
    conversion: str  # "" or what was converted (units, up axis)


# Z-up -> Y-up: the rotation by -90 deg about X (x, y, z) -> (x, z, -y); a proper rotation, so the
# winding (and the outward normals) are kept.
_Z_TO_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # p' = _Z_TO_Y p


def seconds_to_time_codes(stage_or_path, seconds) -> np.ndarray:
    """Time codes of a scene at the given times [s] (its timeCodesPerSecond)."""
    stage = _open(stage_or_path)
    return np.asarray(seconds, dtype=np.float64) * float(stage.GetTimeCodesPerSecond())


def read_scene_colliders(path, seconds=None, time_codes=None, convert: bool = True, root: str = "/") -> SceneColliders:
    """Every UsdGeom.Mesh under ``root`` of the scene file ``path`` as collider triangles.

    seconds: (N,) times [s] of the simulation's frames, converted with the scene's
    timeCodesPerSecond (or pass ``time_codes`` directly); neither: one sample at the earliest
    time. Points are world space (UsdGeom.XformCache.ComputeLocalToWorldTransform at each time,
    so animated transforms and time-sampled points both move the collider). Polygons are
    fan-triangulated, holeIndices faces dropped, leftHanded orientation and mirroring transforms
    re-wound so that counter-clockwise is the outward side. Stage metersPerUnit != 1 and upAxis Z
    are converted to metres and Y up (``convert=False`` refuses them instead).
    """
    name = os.fspath(path) if not isinstance(path, Usd.Stage) else path.GetRootLayer().identifier
    stage = _open(path)
    if seconds is not None and time_codes is not None:
        raise ValueError("pass seconds or time_codes, not both")
    if time_codes is not None:
        codes = np.asarray(time_codes, dtype=np.float64).reshape(-1)
    elif seconds is not None:
        codes = np.asarray(seconds, dtype=np.float64).reshape(-1) * float(stage.GetTimeCodesPerSecond())
    else:
        codes = None
    if codes is not None and (codes.size == 0 or not np.all(np.isfinite(codes))):
        raise SceneColliderError(f"{name}: the times to sample must be a non-empty finite list")
    times = [Usd.TimeCode.EarliestTime()] if codes is None else [Usd.TimeCode(float(c)) for c in codes]

    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    up = str(UsdGeom.GetStageUpAxis(stage))
    if not (np.isfinite(mpu) and mpu > 0):
        raise SceneColliderError(f"{name}: metersPerUnit must be > 0, got {mpu}")
    conversion = []
    if mpu != 1.0:
        conversion.append(f"metersPerUnit {mpu:g} -> 1")
    if up == "Z":
        conversion.append("upAxis Z -> Y")
    elif up != "Y":
        raise SceneColliderError(f"{name}: unknown upAxis {up!r}")
    if conversion and not convert:
        raise SceneColliderError(f"{name}: {', '.join(conversion)} would be needed (the pipeline works in metres, Y up); "
                                 "re-export the scene or read it with convert=True")

    root_prim = stage.GetPrimAtPath(root)
    if not root_prim:
        raise SceneColliderError(f"{name}: no prim at {root}")
    meshes = [p for p in Usd.PrimRange(root_prim, Usd.TraverseInstanceProxies()) if p.IsA(UsdGeom.Mesh)]
    if not meshes:
        raise SceneColliderError(f"{name}: no UsdGeom.Mesh under {root}; a scene collider needs at least one mesh")

    caches = [UsdGeom.XformCache(t) for t in times]
    all_points, all_faces, prims, p_ranges, f_ranges = [], [], [], [], []
    n_points = 0
    for prim in meshes:
        where = f"{name}: {prim.GetPath()}"
        mesh = UsdGeom.Mesh(prim)
        tri = _triangulate(mesh, where)
        frames = []
        for t, cache in zip(times, caches):
            local = mesh.GetPointsAttr().Get(t)
            if local is None or len(local) == 0:
                raise SceneColliderError(f"{where}: no points at time {t}")
            pts = np.asarray(local, dtype=np.float64).reshape(-1, 3)
            if frames and pts.shape != frames[0].shape:
                raise SceneColliderError(f"{where}: {pts.shape[0]} points at time {t}, {frames[0].shape[0]} at the "
                                         "first time (the topology must not change)")
            if tri.size and tri.max() >= pts.shape[0]:
                raise SceneColliderError(f"{where}: faceVertexIndices reach {int(tri.max())} with {pts.shape[0]} points")
            m = np.asarray(cache.GetLocalToWorldTransform(prim), dtype=np.float64)  # row vectors: p' = p M
            world = pts @ m[:3, :3] + m[3, :3]
            if not np.all(np.isfinite(world)):
                bad = int(np.count_nonzero(~np.all(np.isfinite(world), axis=1)))
                raise SceneColliderError(f"{where}: {bad} non-finite points at time {t}")
            if not frames and np.linalg.det(m[:3, :3]) < 0:
                tri = tri[:, [0, 2, 1]]  # mirroring transform: re-wind once (at the first time)
            frames.append(world)
        all_points.append(np.stack(frames))
        all_faces.append(tri + n_points)
        prims.append(str(prim.GetPath()))
        p_ranges.append((n_points, n_points + frames[0].shape[0]))
        f0 = sum(f.shape[0] for f in all_faces[:-1])
        f_ranges.append((f0, f0 + tri.shape[0]))
        n_points += frames[0].shape[0]
    points = np.concatenate(all_points, axis=1) * mpu
    if up == "Z":
        points = points @ _Z_TO_Y.T
    faces = np.concatenate(all_faces).astype(np.int32)
    if faces.shape[0] == 0:
        raise SceneColliderError(f"{name}: the meshes have no faces")
    animated = bool(points.shape[0] > 1 and np.any(points != points[:1]))
    return SceneColliders(points=points, faces=faces, prims=prims, point_ranges=p_ranges, face_ranges=f_ranges,
                          time_codes=np.full(1, np.nan) if codes is None else codes, animated=animated,
                          conversion=", ".join(conversion))


def _open(stage_or_path) -> Usd.Stage:
    if isinstance(stage_or_path, Usd.Stage):
        return stage_or_path
    path = os.fspath(stage_or_path)
    if not os.path.isfile(path):
        raise SceneColliderError(f"{path}: scene file not found")
    try:
        stage = Usd.Stage.Open(path)
    except Exception as exc:  # pxr raises Tf errors for unreadable layers
        raise SceneColliderError(f"{path}: USD could not open the scene ({exc})") from exc
    if stage is None:
        raise SceneColliderError(f"{path}: USD could not open the scene")
    return stage


def _triangulate(mesh: UsdGeom.Mesh, where: str) -> np.ndarray:
    """(T,3) fan triangles of a mesh's polygons, counter-clockwise (leftHanded re-wound)."""
    counts_v = mesh.GetFaceVertexCountsAttr().Get()
    indices_v = mesh.GetFaceVertexIndicesAttr().Get()
    if counts_v is None or indices_v is None:
        raise SceneColliderError(f"{where}: faceVertexCounts/faceVertexIndices are not authored")
    counts = np.asarray(counts_v, dtype=np.int64).reshape(-1)
    indices = np.asarray(indices_v, dtype=np.int64).reshape(-1)
    if counts.size == 0:
        raise SceneColliderError(f"{where}: the mesh has no faces")
    if (counts < 3).any():
        bad = int(np.nonzero(counts < 3)[0][0])
        raise SceneColliderError(f"{where}: face {bad} has {int(counts[bad])} vertices (faceVertexCounts must be >= 3)")
    if int(counts.sum()) != indices.size:
        raise SceneColliderError(f"{where}: faceVertexCounts sum to {int(counts.sum())} but there are "
                                 f"{indices.size} faceVertexIndices")
    if indices.size and indices.min() < 0:
        raise SceneColliderError(f"{where}: negative faceVertexIndices")
    holes_v = mesh.GetHoleIndicesAttr().Get()
    keep = np.ones(counts.size, dtype=bool)
    if holes_v is not None and len(holes_v):
        holes = np.asarray(holes_v, dtype=np.int64)
        keep[holes[(holes >= 0) & (holes < counts.size)]] = False
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # fan: (s, s+k, s+k+1) for k = 1 .. n-2 of every kept polygon
    n_tri = np.where(keep, counts - 2, 0)
    poly = np.repeat(np.arange(counts.size), n_tri)
    k = np.arange(int(n_tri.sum())) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri) + 1
    s = starts[poly]
    tri = np.stack([indices[s], indices[s + k], indices[s + k + 1]], axis=1)
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        tri = tri[:, [0, 2, 1]]
    return tri
