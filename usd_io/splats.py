"""gaussians.usdc: standard UsdVol.ParticleField3DGaussianSplat prims for the body and the
garment, each with the binding primvars that tie a Gaussian to a triangle of its mesh.

Value conventions (same as NVIDIA's gsplat2USD converter, checked in the tests):
  positions       point3f[]   metres, in the prim's space
  orientations    quatf[]     unit quaternions; numpy side (w, x, y, z)
  scales          float3[]    linear standard deviations, metres (the .ply stores log)
  opacities       float[]     linear, in [0, 1] (the .ply stores the logit)
  radiance:sphericalHarmonicsCoefficients  float3[], (degree+1)^2 per Gaussian, grouped per
                  Gaussian, each entry an RGB triple: [dc, sh1, sh2, ...] (the .ply stores
                  f_rest channel-major, see ply.py); elementSize metadata = (degree+1)^2
  radiance:sphericalHarmonicsDegree        int

Binding primvars (interpolation vertex = one value per Gaussian), GaussianAvatars style:
  primvars:binding:parentFaceIndex  int[]    triangle of the parent mesh (rel binding:mesh)
  primvars:binding:localOffset      float3[] t in position = k R_f t + c_f
  primvars:binding:localRotation    quatf[]  q in orientation = q_f * q
  primvars:binding:localLogScale    float3[] s in scale = k exp(s)
with c_f the triangle centroid, R_f = [e, n x e, n] (e the unit first edge v1-v0, n the unit
normal), q_f its quaternion, and k the face scale: the mean of the first edge's length and
the triangle's height over it (solver/gaussians/binding.py owns the formula).
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdVol

from . import _vt
from ._common import UsdInputError, _min_max_over_points, as_finite, define_root
from ._layers import new_stage, save_stage_atomically
from .layout import GAUSSIANS, ROOT_NAME, SPLAT_PARENT_MESH, SPLAT_PRIM

SH_C0 = 0.28209479177387814  # the degree-0 SH basis constant (RGB = 0.5 + SH_C0 * dc)
BINDING_FACE = "binding:parentFaceIndex"
BINDING_OFFSET = "binding:localOffset"
BINDING_ROTATION = "binding:localRotation"
BINDING_LOG_SCALE = "binding:localLogScale"
BINDING_MESH_REL = "binding:mesh"
EXTENT_SIGMAS = 3.0  # extent covers each Gaussian out to 3 standard deviations


@dataclass
class GaussianSplats:
    """One set of Gaussians (the body's or the garment's), numpy in USD's conventions."""

    positions: np.ndarray  # (N,3) float32
    orientations: np.ndarray  # (N,4) float32 unit (w, x, y, z)
    scales: np.ndarray  # (N,3) float32 linear
    opacities: np.ndarray  # (N,) float32 in [0, 1]
    sh_coefficients: np.ndarray  # (N, (d+1)^2, 3) float32
    parent_face_index: np.ndarray | None = None  # (N,) int32
    local_offsets: np.ndarray | None = None  # (N,3)
    local_rotations: np.ndarray | None = None  # (N,4) (w, x, y, z)
    local_log_scales: np.ndarray | None = None  # (N,3)

    @classmethod
    def from_raw(cls, positions, quaternions, log_scales, opacity_logits, sh_coefficients, **binding) -> "GaussianSplats":
        """From the optimiser's raw parameters (3DGS .ply conventions: log scales, opacity
        logits, not necessarily unit (w, x, y, z) quaternions). Scales and opacities stay
        float64 so a .ply written from them holds exactly the raw float32 values."""
        quaternions = np.asarray(quaternions, np.float64)
        return cls(
            positions=np.asarray(positions, np.float32),
            orientations=(quaternions / np.linalg.norm(quaternions, axis=-1, keepdims=True)).astype(np.float32),
            scales=np.exp(np.asarray(log_scales, np.float64)),
            opacities=1.0 / (1.0 + np.exp(-np.asarray(opacity_logits, np.float64))),
            sh_coefficients=np.asarray(sh_coefficients, np.float32),
            **binding,
        )

    @property
    def count(self) -> int:
        return len(self.positions)

    @property
    def sh_degree(self) -> int:
        degree = int(round(np.sqrt(self.sh_coefficients.shape[1]))) - 1
        if (degree + 1) ** 2 != self.sh_coefficients.shape[1]:
            raise UsdInputError(f"sh_coefficients: {self.sh_coefficients.shape[1]} per Gaussian is not (degree+1)^2")
        return degree

    @property
    def has_binding(self) -> bool:
        return self.parent_face_index is not None

    def checked(self, name: str) -> "GaussianSplats":
        """A copy with dtypes fixed and shapes, finiteness and ranges checked."""
        count = len(self.positions)
        sh = as_finite(f"{name}.sh_coefficients", self.sh_coefficients, np.float32, (3,), ndim=3)
        result = GaussianSplats(
            positions=as_finite(f"{name}.positions", self.positions, np.float32, (3,), ndim=2),
            orientations=as_finite(f"{name}.orientations", self.orientations, np.float32, (count, 4), ndim=2),
            scales=as_finite(f"{name}.scales", self.scales, np.float32, (count, 3), ndim=2),
            opacities=as_finite(f"{name}.opacities", self.opacities, np.float32, (count,), ndim=1),
            sh_coefficients=sh,
        )
        if len(sh) != count:
            raise UsdInputError(f"{name}.sh_coefficients: {len(sh)} Gaussians, positions has {count}")
        result.sh_degree  # noqa: B018 - raises on a bad coefficient count
        if (result.scales <= 0).any():
            raise UsdInputError(f"{name}.scales: must be > 0 (linear scales, not log)")
        if (result.opacities < 0).any() or (result.opacities > 1).any():
            raise UsdInputError(f"{name}.opacities: must be in [0, 1] (linear, not logit)")
        norms = np.linalg.norm(result.orientations, axis=1)
        if (norms == 0).any():
            raise UsdInputError(f"{name}.orientations: zero quaternion")
        result.orientations = result.orientations / norms[:, None]
        if self.parent_face_index is not None:
            result.parent_face_index = as_finite(f"{name}.parent_face_index", self.parent_face_index, np.int32, (count,), ndim=1)
            result.local_offsets = as_finite(f"{name}.local_offsets", self.local_offsets, np.float32, (count, 3), ndim=2)
            result.local_rotations = as_finite(f"{name}.local_rotations", self.local_rotations, np.float32, (count, 4), ndim=2)
            result.local_log_scales = as_finite(f"{name}.local_log_scales", self.local_log_scales, np.float32, (count, 3), ndim=2)
        return result


def splat_extent(positions: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """Box containing every Gaussian out to EXTENT_SIGMAS deviations: (2,3), or (N,2,3)
    for per-frame (N,S,3) inputs.

    The box of the centres is padded by the largest reach in the set (per frame), which is
    conservative and, for 300-frame bakes, several times cheaper than padding each
    Gaussian by its own reach."""
    positions = np.asarray(positions, np.float32)
    scales = np.asarray(scales, np.float32)
    low, high = _min_max_over_points(positions)
    per_set = scales.reshape(scales.shape[:-2] + (-1,))
    reach = EXTENT_SIGMAS * (per_set.max(axis=-1) if per_set.shape[-1] else np.zeros(per_set.shape[:-1], np.float32))
    reach = np.asarray(reach, np.float32)[..., None]
    return np.stack([low - reach, high + reach], axis=-2).astype(np.float32)


def _display_colors(sh: np.ndarray) -> np.ndarray:
    return np.clip(0.5 + SH_C0 * sh[:, 0, :], 0.0, 1.0)


def author_splats(stage: Usd.Stage, prim_path: Sdf.Path, splats: GaussianSplats, parent_mesh: Sdf.Path | None) -> None:
    field = UsdVol.ParticleField3DGaussianSplat.Define(stage, prim_path)
    field.CreatePositionsAttr(_vt.vec3f_array(splats.positions))
    field.CreateOrientationsAttr(_vt.quatf_array(splats.orientations))
    field.CreateScalesAttr(_vt.vec3f_array(splats.scales))
    field.CreateOpacitiesAttr(_vt.float_array(splats.opacities))
    coefficients_per_splat = splats.sh_coefficients.shape[1]
    field.CreateRadianceSphericalHarmonicsDegreeAttr(splats.sh_degree)
    sh_attribute = field.CreateRadianceSphericalHarmonicsCoefficientsAttr(
        _vt.vec3f_array(splats.sh_coefficients.reshape(-1, 3))
    )
    # Not a primvar by name, but readers (gsplat2USD's writer does the same) take the
    # per-Gaussian grouping from primvar-style elementSize/interpolation metadata.
    sh_as_primvar = UsdGeom.Primvar(sh_attribute)
    sh_as_primvar.SetElementSize(coefficients_per_splat)
    sh_as_primvar.SetInterpolation(UsdGeom.Tokens.vertex)
    field.CreateExtentAttr(_vt.vec3f_array(splat_extent(splats.positions, splats.scales)))
    # Viewport preview colour for DCCs that cannot draw splats.
    field.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(_vt.vec3f_array(_display_colors(splats.sh_coefficients)))

    if splats.has_binding:
        primvars = UsdGeom.PrimvarsAPI(field)
        vertex = UsdGeom.Tokens.vertex
        primvars.CreatePrimvar(BINDING_FACE, Sdf.ValueTypeNames.IntArray, vertex).Set(_vt.int_array(splats.parent_face_index))
        primvars.CreatePrimvar(BINDING_OFFSET, Sdf.ValueTypeNames.Float3Array, vertex).Set(_vt.vec3f_array(splats.local_offsets))
        primvars.CreatePrimvar(BINDING_ROTATION, Sdf.ValueTypeNames.QuatfArray, vertex).Set(_vt.quatf_array(splats.local_rotations))
        primvars.CreatePrimvar(BINDING_LOG_SCALE, Sdf.ValueTypeNames.Float3Array, vertex).Set(
            _vt.vec3f_array(splats.local_log_scales)
        )
        if parent_mesh is not None:
            field.GetPrim().CreateRelationship(BINDING_MESH_REL, custom=True).SetTargets([parent_mesh])


def write_gaussians(
    path: str | os.PathLike,
    *,
    fps: float,
    provenance: Mapping | None = None,
    body: GaussianSplats | None = None,
    garment: GaussianSplats | None = None,
) -> Path:
    """Write gaussians.usdc with /Avatar/Gaussians/Body and/or /Avatar/Gaussians/Garment."""
    sets = {name: splats.checked(name) for name, splats in (("body", body), ("garment", garment)) if splats is not None}
    if not sets:
        raise UsdInputError("write_gaussians: give body and/or garment splats")
    stage = new_stage(ROOT_NAME, provenance, fps)
    define_root(stage)
    UsdGeom.Xform.Define(stage, GAUSSIANS)
    for name, splats in sets.items():
        author_splats(stage, SPLAT_PRIM[name], splats, SPLAT_PARENT_MESH[name])
    return save_stage_atomically(stage, path)


def read_splat_prim(prim: Usd.Prim, time=Usd.TimeCode.Default()) -> GaussianSplats:
    field = UsdVol.ParticleField3DGaussianSplat(prim)
    count = len(field.GetPositionsAttr().Get(time))
    degree = int(field.GetRadianceSphericalHarmonicsDegreeAttr().Get())
    sh = np.asarray(field.GetRadianceSphericalHarmonicsCoefficientsAttr().Get(time), np.float32)
    splats = GaussianSplats(
        positions=np.asarray(field.GetPositionsAttr().Get(time), np.float32),
        orientations=_vt.quatf_to_numpy(field.GetOrientationsAttr().Get(time)),
        scales=np.asarray(field.GetScalesAttr().Get(time), np.float32),
        opacities=np.asarray(field.GetOpacitiesAttr().Get(time), np.float32),
        sh_coefficients=sh.reshape(count, (degree + 1) ** 2, 3),
    )
    primvars = UsdGeom.PrimvarsAPI(prim)
    face = primvars.GetPrimvar(BINDING_FACE)
    if face and face.HasValue():
        splats.parent_face_index = np.asarray(face.Get(), np.int32)
        splats.local_offsets = np.asarray(primvars.GetPrimvar(BINDING_OFFSET).Get(), np.float32)
        splats.local_rotations = _vt.quatf_to_numpy(primvars.GetPrimvar(BINDING_ROTATION).Get())
        splats.local_log_scales = np.asarray(primvars.GetPrimvar(BINDING_LOG_SCALE).Get(), np.float32)
    return splats


def read_gaussians(stage_or_path, time=Usd.TimeCode.Default()) -> dict[str, GaussianSplats]:
    """{"body": ..., "garment": ...} for the splat sets present (composed stage)."""
    from .readers import open_stage

    stage = open_stage(stage_or_path)
    found = {}
    for name, prim_path in SPLAT_PRIM.items():
        prim = stage.GetPrimAtPath(prim_path)
        if prim and prim.IsA(UsdVol.ParticleField3DGaussianSplat):
            found[name] = read_splat_prim(prim, time)
    return found
