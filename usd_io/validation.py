"""Validation of every layer we write: all registered pxr.UsdValidation validators, plus
the checks those miss (skin primvar sizes, extents, time-sample coverage, NaN).

    issues = validate("out/demo/asset.usda")          # list[ValidationIssue]
    errors = [i for i in issues if i.is_error]
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation

from .readers import open_stage

ERROR = "error"
WARNING = "warning"


@dataclass(frozen=True)
class ValidationIssue:
    severity: str  # "error" | "warning"
    check: str  # "UsdValidation:<validator>" or "avatarbake:<check>"
    message: str
    sites: tuple[str, ...] = field(default=())

    @property
    def is_error(self) -> bool:
        return self.severity == ERROR

    def __str__(self) -> str:
        where = f" at {', '.join(self.sites)}" if self.sites else ""
        return f"[{self.severity}] {self.check}: {self.message}{where}"


class UsdValidationFailed(AssertionError):
    def __init__(self, target: str, errors: list[ValidationIssue]):
        self.errors = errors
        super().__init__(f"{target}: {len(errors)} validation error(s):\n" + "\n".join(map(str, errors)))


def _usd_validation(stage: Usd.Stage) -> list[ValidationIssue]:
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    issues = []
    for error in context.Validate(stage):
        if error.HasNoError():
            continue
        kind = error.GetType()
        severity = ERROR if kind == UsdValidation.ValidationErrorType.Error else WARNING
        validator = error.GetValidator()
        name = validator.GetMetadata().name if validator else error.GetName()
        sites = []
        for site in error.GetSites():
            if site.IsPrim() or site.IsProperty():
                sites.append(str(site.GetPrim().GetPath() if site.IsPrim() else site.GetProperty().GetPath()))
            elif site.GetLayer():
                sites.append(site.GetLayer().identifier)
        issues.append(ValidationIssue(severity, f"UsdValidation:{name}", error.GetMessage(), tuple(sites)))
    return issues


def _check_skinning(stage: Usd.Stage) -> list[ValidationIssue]:
    issues = []
    check = "avatarbake:skinning"
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdSkel.BindingAPI):
            continue
        binding = UsdSkel.BindingAPI(prim)
        indices, weights = binding.GetJointIndicesPrimvar(), binding.GetJointWeightsPrimvar()
        if not (indices.HasAuthoredValue() or weights.HasAuthoredValue()):
            continue
        site = (str(prim.GetPath()),)
        if not (indices.HasAuthoredValue() and weights.HasAuthoredValue()):
            issues.append(ValidationIssue(ERROR, check, "jointIndices and jointWeights must both be authored", site))
            continue
        element_size = indices.GetElementSize()
        if weights.GetElementSize() != element_size:
            issues.append(ValidationIssue(ERROR, check, f"elementSize differs: jointIndices {element_size}, jointWeights {weights.GetElementSize()}", site))
            continue
        index_values, weight_values = indices.Get(), weights.Get()
        if len(index_values) != len(weight_values):
            issues.append(ValidationIssue(ERROR, check, f"{len(index_values)} jointIndices vs {len(weight_values)} jointWeights", site))
        if indices.GetInterpolation() == UsdGeom.Tokens.vertex and prim.IsA(UsdGeom.PointBased):
            point_count = len(UsdGeom.PointBased(prim).GetPointsAttr().Get() or [])
            if len(index_values) != point_count * element_size:
                issues.append(ValidationIssue(
                    ERROR, check, f"{len(index_values)} jointIndices != {point_count} points x elementSize {element_size}", site))
        skeleton = binding.GetInheritedSkeleton()
        if skeleton and len(index_values):
            joint_count = len(skeleton.GetJointsAttr().Get() or [])
            index_array = np.asarray(index_values)
            if index_array.min() < 0 or index_array.max() >= joint_count:
                issues.append(ValidationIssue(ERROR, check, f"jointIndices outside [0, {joint_count})", site))
    return issues


def _check_extents(stage: Usd.Stage) -> list[ValidationIssue]:
    issues = []
    check = "avatarbake:extent"
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Boundable):
            continue
        extent = UsdGeom.Boundable(prim).GetExtentAttr()
        site = (str(prim.GetPath()),)
        if not extent.HasAuthoredValue():
            if prim.IsDefined():  # an `over` in a cache layer need not repeat the extent
                issues.append(ValidationIssue(ERROR, check, "boundable without an authored extent", site))
            continue
        # Animated geometry needs an extent sampled wherever the geometry is.
        geometry_names = ("points", "positions")
        for name in geometry_names:
            geometry = prim.GetAttribute(name)
            if geometry and geometry.GetNumTimeSamples() > 0:
                missing = set(geometry.GetTimeSamples()) - set(extent.GetTimeSamples())
                if missing:
                    issues.append(ValidationIssue(
                        ERROR, check, f"{name} is time-sampled but extent lacks {len(missing)} of its samples", site))
    return issues


def _check_time_coverage(stage: Usd.Stage, shot_range: tuple[float, float] | None) -> list[ValidationIssue]:
    check = "avatarbake:timeSamples"
    if shot_range is None:
        if not stage.HasAuthoredTimeCodeRange():
            return []
        shot_range = (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    start, end = shot_range
    issues = []
    for prim in stage.Traverse():
        for attribute in prim.GetAttributes():
            count = attribute.GetNumTimeSamples()
            if count == 0:
                continue
            times = np.asarray(attribute.GetTimeSamples())
            site = (str(attribute.GetPath()),)
            if times[0] > start or times[-1] < end:
                issues.append(ValidationIssue(
                    ERROR, check, f"samples span [{times[0]}, {times[-1]}], shot is [{start}, {end}]", site))
            elif count > 1 and np.diff(times).max() > 1.0 + 1e-9:
                issues.append(ValidationIssue(ERROR, check, f"gap of {np.diff(times).max()} time codes between samples", site))
    return issues


def _non_finite_count(value) -> int:
    if value is None:
        return 0
    if isinstance(value, float):
        return 0 if math.isfinite(value) else 1
    if isinstance(value, (str, bool, int, Sdf.AssetPath)):
        return 0
    try:
        array = np.asarray(value)
    except Exception:
        return 0
    if array.dtype.kind not in "fc":
        return 0
    return int(np.count_nonzero(~np.isfinite(array)))


def _check_finite(stage: Usd.Stage) -> list[ValidationIssue]:
    issues = []
    check = "avatarbake:finite"
    for prim in stage.Traverse():
        for attribute in prim.GetAttributes():
            bad = _non_finite_count(attribute.Get()) if attribute.HasAuthoredValue() else 0
            samples = attribute.GetTimeSamples()
            for time in samples:
                bad += _non_finite_count(attribute.Get(time))
            if bad:
                issues.append(ValidationIssue(ERROR, check, f"{bad} NaN/inf values", (str(attribute.GetPath()),)))
    return issues


def validate(stage_or_path, *, shot_range: tuple[float, float] | None = None) -> list[ValidationIssue]:
    """All issues (errors and warnings) of a layer, opened as a stage with what it composes.

    shot_range: (start, end) time codes that time samples must cover; defaults to the
    stage's own start/end when it authors them."""
    stage = open_stage(stage_or_path)
    return (
        _usd_validation(stage)
        + _check_skinning(stage)
        + _check_extents(stage)
        + _check_time_coverage(stage, shot_range)
        + _check_finite(stage)
    )


def validation_errors(stage_or_path, **kwargs) -> list[ValidationIssue]:
    return [issue for issue in validate(stage_or_path, **kwargs) if issue.is_error]


def assert_valid(stage_or_path, **kwargs) -> None:
    """Raise UsdValidationFailed listing every error."""
    errors = validation_errors(stage_or_path, **kwargs)
    if errors:
        target = stage_or_path.GetRootLayer().identifier if isinstance(stage_or_path, Usd.Stage) else str(stage_or_path)
        raise UsdValidationFailed(target, errors)
