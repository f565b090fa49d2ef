"""The physics half of the pipeline end to end through the CLI on a tiny capture."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from tiny_capture import QUICK_APPEARANCE, cli, write_tiny_capture  # noqa: E402

PROJECT = """\
[project]
name = "tiny"

[fit_physics]
frames = 3
iterations = 2
dx = 0.05
substeps = 20
sensitivity = false

[simulate]
dx = {dx}
substeps = 20

[eval_physics]
samples = 2000
oracle_decades = [-0.5, 0.0, 0.5]
oracle_refine = false

[[motion]]
name = "test"
source = "capture:test"
""" + QUICK_APPEARANCE


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    write_tiny_capture(root / "capture")
    (root / "avatarbake.toml").write_text(PROJECT.format(dx=0.05))
    cli(root, "build", "-j", "2", "bake", "eval_physics")
    return root


@pytest.mark.slow
def test_outputs_are_valid_usd_and_reports(built):
    import usd_io

    out = built / "out"
    for layer in ("rig/body.usdc", "garment/garment.usdc", "fit_physics/physics.usda", "asset/asset.usda",
                  "bake/test/cache.usdc"):
        assert usd_io.validation_errors(out / layer) == [], layer
    assert usd_io.validation_errors(out / "bake/test/shot.usda", shot_range=(4.0, 7.0)) == []
    fit = json.loads((out / "fit_physics/fit.json").read_text())
    for key in ("iterations", "simulations", "device", "jacobian_singular_values", "loss_curve"):
        assert key in fit
    assert "wall_s" not in fit        # clock readings go to the provenance file: same inputs, same bytes
    assert json.loads((out / "fit_physics/avatarbake.provenance.json").read_text())["info"]["fit_wall_s"] > 0
    assert fit["simulations"] >= 5 + 3       # the scan batch plus one LM iteration at least
    evaluation = json.loads((out / "eval_physics/eval_physics.json").read_text())
    for label in ("fitted", "default", "isotropic"):
        assert evaluation[label]["cd_x1e3"] >= 0 and 0 <= evaluation[label]["fscore"] <= 100
    assert evaluation["frames"] == 4
    sweep = evaluation["oracle"]["sweep"]
    assert [round(r["youngs_modulus"] / evaluation["fitted"]["youngs_modulus"], 6) for r in sweep] == \
        [round(10 ** -0.5, 6), 1.0, round(10 ** 0.5, 6)]
    # each E is simulated as the simulate stage simulates: the sweep's run at the fitted E, made
    # again by eval_physics, lands where the simulate stage's run did
    assert sweep[1]["cd_x1e3"] == pytest.approx(evaluation["fitted"]["cd_x1e3"], rel=1e-4)
    assert evaluation["oracle"]["best"]["cd_x1e3"] == min(r["cd_x1e3"] for r in sweep)
    for label in ("fitted", "default", "isotropic"):
        assert 0 <= evaluation[label]["p99_edge_strain"] <= evaluation[label]["max_edge_strain"]
    assert set(evaluation["checks"]) >= {"fitted_not_worse_than_default", "fitted_e_over_oracle_e"}
    # The bake carries the fitted physics through the asset's physics layer.
    physics = usd_io.read_garment_physics(out / "bake/test/shot.usda")
    fitted = json.loads((out / "fit_physics/physics.json").read_text())["physics"]
    assert physics["youngsModulus"] == pytest.approx(fitted["youngsModulus"], rel=1e-6)
    baked = usd_io.read_baked_garment(out / "bake/test/shot.usda")
    import numpy as np
    with np.load(out / "simulate/test/garment.npz") as sim:
        assert np.abs(np.asarray(baked.points) - sim["positions"]).max() < 1e-6


@pytest.mark.slow
def test_changed_simulation_parameter_rebuilds_only_downstream(built):
    cli(built, "build", "bake", "eval_physics")
    (built / "avatarbake.toml").write_text(PROJECT.format(dx=0.06))
    plan = cli(built, "build", "--dry-run", "bake", "eval_physics").stdout
    runs = sorted(line.split()[1] for line in plan.splitlines() if line.startswith(("run", "pending")))
    assert runs == ["bake[test]", "eval_physics", "simulate[test]"]


@pytest.mark.slow
def test_a_physics_only_capture_builds_the_physics_and_refuses_appearance_by_name(tmp_path):
    import subprocess

    write_tiny_capture(tmp_path / "capture", cameras=0)
    (tmp_path / "avatarbake.toml").write_text(PROJECT.format(dx=0.05))
    cli(tmp_path, "build", "eval_physics")
    evaluation = json.loads((tmp_path / "out/eval_physics/eval_physics.json").read_text())
    assert evaluation["frames"] == 4 and evaluation["settings"]["start"] == "tracked velocity"
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(tmp_path), "build", "fit_appearance"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2          # a capture that cannot serve the stage: bad input
    assert "physics-only" in proc.stdout + proc.stderr and "fit_appearance" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_package_moves_anywhere_and_keeps_every_layer_and_the_overrides(built, tmp_path):
    """`avatarbake package`: asset + shot with all they compose, the project's overrides layer
    (outside the build folder) included; moved elsewhere it opens with the same garment points."""
    import shutil

    import numpy as np
    from pxr import Sdf, Usd

    import usd_io
    from usd_io import layout
    from usd_io.package import outside_paths

    overrides = built / "overrides" / "asset.usda"
    overrides.parent.mkdir(exist_ok=True)
    layer = Sdf.Layer.CreateNew(str(overrides))
    garment = Sdf.CreatePrimInLayer(layer, layout.GARMENT)
    garment.specifier = Sdf.SpecifierOver
    Sdf.AttributeSpec(garment, "garmentPhysics:density", Sdf.ValueTypeNames.Float).default = 123.0
    layer.Save()
    cli(built, "build", "bake")                       # the asset now sublayers the overrides
    cli(built, "package", "test", "--out", str(tmp_path / "pkg"), "--usdz")
    moved = tmp_path / "elsewhere" / "handoff"
    moved.parent.mkdir()
    shutil.move(tmp_path / "pkg", moved)
    shutil.rmtree(built / "overrides")               # the package must not need the original
    shot = moved / "bake" / "test" / "shot.usda"
    assert outside_paths(shot, moved) == []
    assert (moved / "external" / "overrides" / "asset.usda").is_file() and (moved / "test.usdz").is_file()
    assert usd_io.validation_errors(shot) == []
    assert usd_io.validation_errors(moved / "test.usdz") == []
    np.testing.assert_array_equal(usd_io.read_baked_garment(moved / "test.usdz").points,
                                  usd_io.read_baked_garment(shot).points)
    original = usd_io.read_baked_garment(built / "out" / "bake" / "test" / "shot.usda")
    copy = usd_io.read_baked_garment(shot)
    assert len(copy.time_codes) == len(original.time_codes) >= 4
    np.testing.assert_array_equal(copy.points, original.points)
    stage = Usd.Stage.Open(str(shot))
    assert stage.GetPrimAtPath(layout.GARMENT).GetAttribute("garmentPhysics:density").Get() == pytest.approx(123.0)
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "validate", "--as-consumer", str(shot)],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, PXR_PLUGINPATH_NAME=str(moved / "plugin")))
    assert proc.returncode == 0, proc.stdout + proc.stderr
