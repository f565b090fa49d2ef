"""Validation of time-sampled splats (issue 4): each check is shown to fire on a bake broken on
purpose, through Sdf edits of a valid cache, and not to fire on the valid one."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Vt

import usd_io
from usd_io import layout
from usd_test_data import FPS, assert_no_validation_errors
from test_usd_bake import FRAMES, START, garment_motion, splat_motion, walk_motion

GARMENT_SPLATS = layout.GARMENT_SPLATS


@pytest.fixture
def baked(built_asset, grid_garment, cylinder_rig, request):
    """A fresh valid bake (with splats) per test, and its cache layer opened for editing."""
    folder = built_asset["folder"] / "bake" / f"broken_{request.node.name.replace('[', '_').replace(']', '')}"
    cache, shot = usd_io.write_bake(
        folder, asset_path=built_asset["asset"], fps=FPS, garment_points=garment_motion(grid_garment["rest_points"]),
        splats={"garment": splat_motion(20), "body": splat_motion(30)},
        body_joint_local_transforms=walk_motion(cylinder_rig), start_time_code=START)
    return dict(cache=cache, shot=shot, layer=Sdf.Layer.FindOrOpen(str(cache)))


def property_path(name: str) -> Sdf.Path:
    return GARMENT_SPLATS.AppendProperty(name)


def fired(path) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for issue in usd_io.validation_errors(path, shot_range=(START, START + FRAMES - 1)):
        found.setdefault(issue.check, []).append(issue.message)
    return found


def test_valid_splat_bake_has_no_errors(baked):
    assert_no_validation_errors(baked["cache"])
    assert_no_validation_errors(baked["shot"])


def test_orientation_missing_a_sample_is_an_error(baked):
    baked["layer"].EraseTimeSample(property_path("orientations"), START + 5)
    baked["layer"].Save()
    errors = fired(baked["shot"])
    assert any("orientations lacks 1" in m for m in errors["avatarbake:splats"]), errors


def test_nan_in_splat_positions_is_an_error(baked):
    layer, path = baked["layer"], property_path("positions")
    positions = np.array(layer.QueryTimeSample(path, START + 3), np.float32)
    positions[7, 1] = np.nan
    layer.SetTimeSample(path, START + 3, Vt.Vec3fArray.FromNumpy(positions))
    layer.Save()
    assert "avatarbake:finite" in fired(baked["cache"])


def test_splat_positions_need_a_sampled_extent(baked):
    baked["layer"].GetAttributeAtPath(property_path("extent")).ClearInfo("timeSamples")
    baked["layer"].Save()
    assert any("extent lacks" in m for m in fired(baked["cache"])["avatarbake:extent"])


def test_extent_must_contain_the_splats(baked):
    layer, path = baked["layer"], property_path("extent")
    box = np.array(layer.QueryTimeSample(path, START + 8), np.float32)
    box[1, 0] = box[0, 0] + 0.01  # shrink the box in x: most centres fall outside
    layer.SetTimeSample(path, START + 8, Vt.Vec3fArray.FromNumpy(box))
    layer.Save()
    messages = fired(baked["cache"])["avatarbake:extent"]
    assert any("positions outside the extent at 1 time sample(s), first at 1009" in m for m in messages), messages


def test_splat_count_must_match_the_asset(baked):
    """The cache alone is self-consistent; composed over the asset, 19 positions for 20
    opacities and SH groups is an error."""
    layer = baked["layer"]
    for name in ("positions", "orientations", "scales"):
        path = property_path(name)
        for time in layer.ListTimeSamplesForPath(path):
            value = layer.QueryTimeSample(path, time)
            layer.SetTimeSample(path, time, type(value)(list(value)[:-1]))
    layer.Save()
    assert "avatarbake:splats" not in fired(baked["cache"])
    messages = fired(baked["shot"])["avatarbake:splats"]
    assert any("19 positions for 20 opacities" in m for m in messages), messages
    assert any("19 positions for 20 SH coefficient groups" in m for m in messages), messages


def test_log_scales_are_an_error(baked):
    layer, path = baked["layer"], property_path("scales")
    layer.SetTimeSample(path, START, Vt.Vec3fArray.FromNumpy(np.log(np.array(layer.QueryTimeSample(path, START), np.float32))))
    layer.Save()
    assert any("scales <= 0" in m for m in fired(baked["cache"])["avatarbake:splats"])


def test_non_unit_orientations_are_an_error(baked):
    layer, path = baked["layer"], property_path("orientations")
    quats = layer.QueryTimeSample(path, START + 1)
    layer.SetTimeSample(path, START + 1, Vt.QuatfArray([q * 2.0 for q in quats]))
    layer.Save()
    assert any("not unit quaternions" in m for m in fired(baked["cache"])["avatarbake:splats"])


def test_splat_samples_must_cover_the_shot(baked):
    layer = baked["layer"]
    for name in ("positions", "orientations", "scales", "extent"):
        layer.EraseTimeSample(property_path(name), START + FRAMES - 1)
    layer.Save()
    assert "avatarbake:splats" not in fired(baked["shot"])  # consistent with each other, but short of the shot
    short = {site for issue in usd_io.validation_errors(baked["shot"]) if issue.check == "avatarbake:timeSamples"
             for site in issue.sites}
    assert short == {str(property_path(name)) for name in ("positions", "orientations", "scales", "extent")}
