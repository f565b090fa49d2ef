"""Validation of every layer we write: all registered pxr.UsdValidation validators, plus
the checks those miss (skin primvar sizes, extents, splat arrays, time-sample coverage, NaN).

    issues = validate("out/demo/asset.usda")          # list[ValidationIssue]
    errors = [i for i in issues if i.is_error]
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, UsdVol

from ._common import _min_max_over_points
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


def _all_prims(stage: Usd.Stage):
    """Every prim, `over`s included: a cache or clip layer validated on its own holds only
    `over`s, which Usd.Stage.Traverse's default predicate (defined prims) would skip."""
    return stage.Traverse(Usd.PrimAllPrimsPredicate)


def _looks_like(prim: Usd.Prim, schema, attribute_names: tuple[str, ...]) -> bool:
    """prim is a `schema`, or a typeless `over` (a layer validated alone, whose types come from
    the layers it is composed over) that authors all of `attribute_names`."""
    if prim.IsA(schema):
        return True
    return not prim.GetTypeName() and all(prim.HasAttribute(name) for name in attribute_names)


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
    for prim in _all_prims(stage):
        if not prim.IsA(UsdGeom.Boundable):
            if prim.GetTypeName() or not any(prim.HasAttribute(name) for name in ("points", "positions")):
                continue  # not geometry; a typeless over with points/positions still needs an extent
        extent = UsdGeom.Boundable(prim).GetExtentAttr()
        site = (str(prim.GetPath()),)
        has_extent = bool(extent) and extent.HasAuthoredValue()
        if not has_extent and prim.IsDefined():  # an `over` in a cache layer need not repeat a static extent
            issues.append(ValidationIssue(ERROR, check, "boundable without an authored extent", site))
        extent_times = set(extent.GetTimeSamples()) if has_extent else set()
        # Animated geometry needs an extent sampled wherever the geometry is (an `over` too).
        geometry_names = ("points", "positions")
        for name in geometry_names:
            geometry = prim.GetAttribute(name)
            if geometry and geometry.GetNumTimeSamples() > 0:
                missing = set(geometry.GetTimeSamples()) - extent_times
                if missing:
                    issues.append(ValidationIssue(
                        ERROR, check, f"{name} is time-sampled but extent lacks {len(missing)} of its samples", site))
    return issues


EXTENT_TOLERANCE = 1e-5  # metres: float32 rounding of boxes computed from the same points


def _check_extent_contains(stage: Usd.Stage) -> list[ValidationIssue]:
    """Each time sample of `points`/`positions` lies inside the extent at that time (a stale
    or misplaced extent culls animated geometry in renderers)."""
    issues = []
    check = "avatarbake:extent"
    for prim in _all_prims(stage):
        if not prim.IsA(UsdGeom.Boundable) and prim.GetTypeName():
            continue
        extent = prim.GetAttribute(UsdGeom.Tokens.extent)
        for name in ("points", "positions"):
            geometry = prim.GetAttribute(name)
            if not geometry or not extent or geometry.GetNumTimeSamples() == 0 or extent.GetNumTimeSamples() == 0:
                continue
            outside = []
            for time in geometry.GetTimeSamples():
                values, box = geometry.Get(time), extent.Get(time)
                if values is None or box is None or len(values) == 0:
                    continue
                # A float32 view of the Vt array (no conversion) and the halving min/max reduction.
                low, high = _min_max_over_points(np.asarray(values))
                box = np.asarray(box, np.float64)
                if (low < box[0] - EXTENT_TOLERANCE).any() or (high > box[1] + EXTENT_TOLERANCE).any():
                    outside.append(time)
            if outside:
                issues.append(ValidationIssue(
                    ERROR, check, f"{name} outside the extent at {len(outside)} time sample(s), first at {outside[0]}",
                    (str(prim.GetPath()),)))
    return issues


def _check_splats(stage: Usd.Stage) -> list[ValidationIssue]:
    """ParticleField3DGaussianSplat prims: positions, orientations and scales sampled at the
    same times (a reader interpolating one without the others would tear Gaussians apart);
    at every sample (and the default) one orientation and one scale per position, as many as
    the opacities and SH coefficient groups the asset defines; unit quaternions; scales > 0
    (linear standard deviations, not log)."""
    issues = []
    check = "avatarbake:splats"
    for prim in _all_prims(stage):
        if not _looks_like(prim, UsdVol.ParticleField3DGaussianSplat, ("positions", "orientations", "scales")):
            continue
        field = UsdVol.ParticleField3DGaussianSplat(prim)
        site = (str(prim.GetPath()),)
        attributes = {"positions": field.GetPositionsAttr(), "orientations": field.GetOrientationsAttr(),
                      "scales": field.GetScalesAttr()}
        sample_times = {name: attribute.GetTimeSamples() for name, attribute in attributes.items()}
        union = sorted(set().union(*sample_times.values()))
        if union:
            for name, times in sample_times.items():
                if len(times) != len(union):
                    issues.append(ValidationIssue(
                        ERROR, check, f"{name} lacks {len(union) - len(times)} of the splats' {len(union)} time samples", site))
        expected = {}
        opacities = field.GetOpacitiesAttr().Get()
        if opacities is not None:
            expected["opacities"] = len(opacities)
        degree = field.GetRadianceSphericalHarmonicsDegreeAttr().Get()
        coefficients = field.GetRadianceSphericalHarmonicsCoefficientsAttr().Get()
        if coefficients is not None and degree is not None:
            expected["SH coefficient groups"] = len(coefficients) / (int(degree) + 1) ** 2
        problems: dict[str, list] = {}
        for time in [Usd.TimeCode.Default()] + [Usd.TimeCode(t) for t in union]:
            values = {name: attribute.Get(time) for name, attribute in attributes.items()}
            if values["positions"] is None:
                continue
            where = "default" if time.IsDefault() else time.GetValue()
            count = len(values["positions"])
            for name in ("orientations", "scales"):
                if values[name] is not None and len(values[name]) != count:
                    problems.setdefault(f"{len(values[name])} {name} for {count} positions", []).append(where)
            for name, number in expected.items():
                if number != count:
                    problems.setdefault(f"{count} positions for {number:g} {name}", []).append(where)
            if values["orientations"] is not None and len(values["orientations"]):
                quats = np.asarray(values["orientations"]).reshape(-1, 4)
                squared = np.einsum("nk,nk->n", quats, quats)
                if np.abs(squared - 1.0).max() > 2e-3:  # |q| within 1e-3 of 1
                    problems.setdefault("orientations are not unit quaternions", []).append(where)
            if values["scales"] is not None and len(values["scales"]) and np.asarray(values["scales"]).min() <= 0:
                problems.setdefault("scales <= 0 (scales are linear standard deviations)", []).append(where)
        for message, times in problems.items():
            issues.append(ValidationIssue(ERROR, check, f"{message} (at {len(times)} time(s), first {times[0]})", site))
    return issues


def _check_time_coverage(stage: Usd.Stage, shot_range: tuple[float, float] | None) -> list[ValidationIssue]:
    check = "avatarbake:timeSamples"
    if shot_range is None:
        if not stage.HasAuthoredTimeCodeRange():
            return []
        shot_range = (stage.GetStartTimeCode(), stage.GetEndTimeCode())
    start, end = shot_range
    issues = []
    for prim in _all_prims(stage):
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
    for prim in _all_prims(stage):
        for attribute in prim.GetAttributes():
            bad = _non_finite_count(attribute.Get()) if attribute.HasAuthoredValue() else 0
            samples = attribute.GetTimeSamples()
            for time in samples:
                bad += _non_finite_count(attribute.Get(time))
            if bad:
                issues.append(ValidationIssue(ERROR, check, f"{bad} NaN/inf values", (str(attribute.GetPath()),)))
    return issues


def _check_applied_schemas(stage: Usd.Stage) -> list[ValidationIssue]:
    """An API schema a prim's layers apply (apiSchemas metadata) that this process's schema
    registry does not know: USD drops it from GetAppliedSchemas without a word, so an
    application without our plugin sees a garment with no physics."""
    from schemas import SCHEMAS_DIR

    from ._plugin import GARMENT_PHYSICS_API

    issues = []
    for prim in _all_prims(stage):
        authored = prim.GetMetadata("apiSchemas")
        if not authored:
            continue
        applied = set(prim.GetAppliedSchemas())
        for name in authored.ApplyOperations([]):
            if name in applied or Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(name.split(":")[0]) is not None:
                continue
            if name == GARMENT_PHYSICS_API:
                issues.append(ValidationIssue(ERROR, "avatarbake:SchemaRegistered",
                                              f"{name} is applied but not registered in this USD: its values are "
                                              f"invisible to schema queries. Set PXR_PLUGINPATH_NAME={SCHEMAS_DIR} "
                                              f"(the plugin's plugInfo.json) in the application's environment",
                                              (str(prim.GetPath()),)))
            else:
                issues.append(ValidationIssue(WARNING, "avatarbake:SchemaRegistered",
                                              f"API schema {name} is applied but not registered", (str(prim.GetPath()),)))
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
        + _check_extent_contains(stage)
        + _check_splats(stage)
        + _check_time_coverage(stage, shot_range)
        + _check_finite(stage)
        + _check_applied_schemas(stage)
    )


def validation_errors(stage_or_path, **kwargs) -> list[ValidationIssue]:
    return [issue for issue in validate(stage_or_path, **kwargs) if issue.is_error]


def assert_valid(stage_or_path, **kwargs) -> None:
    """Raise UsdValidationFailed listing every error."""
    errors = validation_errors(stage_or_path, **kwargs)
    if errors:
        target = stage_or_path.GetRootLayer().identifier if isinstance(stage_or_path, Usd.Stage) else str(stage_or_path)
        raise UsdValidationFailed(target, errors)
