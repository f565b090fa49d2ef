"""usd_io.validate: every registered UsdValidation validator plus our own checks. Each
check is shown to fire on a deliberately broken layer (so 'zero errors' elsewhere means
something)."""
from __future__ import annotations

from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

import usd_io


def conventional_stage(path) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Avatar").GetPrim())
    return stage


def triangle(stage, path="/Avatar/Tri", extent=True) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    if extent:
        mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    return mesh


def checks_fired(path) -> set[str]:
    return {issue.check for issue in usd_io.validation_errors(path)}


def test_clean_layer_has_no_errors(tmp_path):
    stage = conventional_stage(tmp_path / "ok.usda")
    triangle(stage)
    stage.Save()
    assert usd_io.validation_errors(tmp_path / "ok.usda") == []


def test_usd_validation_errors_are_reported(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    triangle(stage, "/Tri")
    stage.Save()
    messages = " ".join(issue.message for issue in usd_io.validation_errors(tmp_path / "bare.usda"))
    assert "defaultPrim" in messages and "upAxis" in messages and "metersPerUnit" in messages


def test_missing_extent_is_an_error(tmp_path):
    stage = conventional_stage(tmp_path / "a.usda")
    triangle(stage, extent=False)
    stage.Save()
    assert "avatarbake:extent" in checks_fired(tmp_path / "a.usda")


def test_animated_points_need_animated_extent(tmp_path):
    stage = conventional_stage(tmp_path / "a.usda")
    mesh = triangle(stage)
    for time in range(3):
        mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, time), (1, 0, 0), (0, 1, 0)]), time)
    stage.Save()
    assert "avatarbake:extent" in checks_fired(tmp_path / "a.usda")


def test_nan_is_an_error(tmp_path):
    stage = conventional_stage(tmp_path / "a.usda")
    mesh = triangle(stage)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (1, 0, float("nan")), (0, 1, 0)]), 4.0)
    stage.Save()
    assert "avatarbake:finite" in checks_fired(tmp_path / "a.usda")


def test_time_samples_must_cover_the_shot(tmp_path):
    stage = conventional_stage(tmp_path / "a.usda")
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(10)
    mesh = triangle(stage)
    for time in range(6):  # stops half way
        mesh.GetPointsAttr().Set(mesh.GetPointsAttr().Get(), time)
        mesh.GetExtentAttr().Set(mesh.GetExtentAttr().Get(), time)
    stage.Save()
    issues = [i for i in usd_io.validation_errors(tmp_path / "a.usda") if i.check == "avatarbake:timeSamples"]
    assert issues and "[0.0, 5.0]" in issues[0].message
    # An explicit shot range replaces the stage's own: [2, 5] is covered.
    assert not any(i.check == "avatarbake:timeSamples" for i in usd_io.validation_errors(tmp_path / "a.usda", shot_range=(2, 5)))


def test_skin_element_size_mismatch_is_an_error(tmp_path):
    stage = conventional_stage(tmp_path / "a.usda")
    root = UsdSkel.Root.Define(stage, "/Avatar/Body")
    root.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    skeleton = UsdSkel.Skeleton.Define(stage, "/Avatar/Body/Skeleton")
    skeleton.CreateJointsAttr(["a", "a/b"])
    skeleton.CreateBindTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(1)]))
    skeleton.CreateRestTransformsAttr(Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(1)]))
    skeleton.CreateExtentAttr([(0, 0, 0), (0, 0, 0)])
    mesh = triangle(stage, "/Avatar/Body/Tri")
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    binding.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray([0, 1, 0, 1, 0, 1]))
    binding.CreateJointWeightsPrimvar(False, 3).Set(Vt.FloatArray([1, 0, 0, 1, 0, 0, 1, 0, 0]))
    stage.Save()
    issues = [i for i in usd_io.validation_errors(tmp_path / "a.usda") if i.check == "avatarbake:skinning"]
    assert issues and "elementSize" in issues[0].message


def test_assert_valid_raises_with_every_error(tmp_path):
    stage = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    triangle(stage, "/Tri", extent=False)
    stage.Save()
    try:
        usd_io.assert_valid(tmp_path / "bare.usda")
    except usd_io.UsdValidationFailed as failure:
        assert len(failure.errors) >= 4 and "avatarbake:extent" in str(failure)
    else:
        raise AssertionError("assert_valid accepted a broken layer")


def _physics_layer(path):
    usd_io.write_physics_overlay(path, physics={"youngsModulus": 2.0e6}, fps=25.0, provenance={"test": True},
                                 body_friction=0.5)
    return path


def _validate_cli(*args, plugin_path=None):
    """`avatarbake validate` in a fresh process, PXR_PLUGINPATH_NAME set only when given."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    if plugin_path is not None:
        env["PXR_PLUGINPATH_NAME"] = str(plugin_path)
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "validate", *map(str, args)],
                          capture_output=True, text=True, timeout=120, env=env)


def test_an_applied_schema_the_application_cannot_see_is_an_error_naming_the_plugin(tmp_path):
    """What a DCC without our plugin gets: GarmentPhysicsAPI vanishes from GetAppliedSchemas."""
    from schemas import SCHEMAS_DIR

    layer = _physics_layer(tmp_path / "physics.usda")
    assert _validate_cli(layer).returncode == 0
    proc = _validate_cli("--as-consumer", layer)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "GarmentPhysicsAPI is applied but not registered" in proc.stdout
    assert f"PXR_PLUGINPATH_NAME={SCHEMAS_DIR}" in proc.stdout and "/Avatar/Garment" in proc.stdout
    with_plugin = _validate_cli("--as-consumer", layer, plugin_path=SCHEMAS_DIR)
    assert with_plugin.returncode == 0, with_plugin.stdout


def test_validate_exits_like_usdchecker(tmp_path):
    stage = conventional_stage(tmp_path / "nan.usda")
    triangle(stage).GetPointsAttr().Set([(0, 0, 0), (float("nan"), 0, 0), (0, 1, 0)])
    stage.Save()
    proc = _validate_cli(tmp_path / "nan.usda")
    assert proc.returncode == 1 and "NaN" in proc.stdout and "FAILED" in proc.stdout
    assert _validate_cli(tmp_path / "missing.usda").returncode == 2
    (tmp_path / "junk.usda").write_text("not usd at all\n")
    assert _validate_cli(tmp_path / "junk.usda").returncode == 2
