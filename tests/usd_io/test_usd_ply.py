"""3DGS .ply export/import (the de-facto INRIA layout) and its agreement with NVIDIA's
gsplat2USD converter (run from its own virtual environment, as it pins its own numpy)."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdVol

import usd_io
from usd_io import layout
from usd_io.ply import ply_property_names
from usd_test_data import FPS, assert_no_validation_errors, random_splats

REPO = Path(__file__).resolve().parents[2]
GSPLAT2USD_PYTHON = Path(os.environ.get("AVATARBAKE_GSPLAT2USD_PYTHON", REPO / ".venv-gsplat2usd" / "bin" / "python"))
GSPLAT2USD_HOWTO = (
    "python3.11 -m venv .venv-gsplat2usd && .venv-gsplat2usd/bin/pip install 'gsplat2usd[usd]==0.1.5'"
)


def ply_header(path: Path) -> list[str]:
    lines = []
    with open(path, "rb") as stream:
        while (line := stream.readline().decode("ascii").strip()) != "end_header":
            lines.append(line)
    return lines


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_ply_layout_is_the_de_facto_3dgs_one(tmp_path, degree):
    path = usd_io.write_gaussians_ply(tmp_path / "s.ply", random_splats(7, degree, seed=degree))
    header = ply_header(path)
    assert header[:3] == ["ply", "format binary_little_endian 1.0", "element vertex 7"]
    names = [line.split()[2] for line in header[3:]]
    assert all(line.split()[1] == "float" for line in header[3:])
    rest = [f"f_rest_{i}" for i in range(3 * ((degree + 1) ** 2 - 1))]
    assert names == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", *rest,
                     "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    assert names == ply_property_names(degree)


def test_ply_stores_logit_opacity_log_scale_wxyz_and_channel_major_rest(tmp_path):
    splats = random_splats(4, 1, seed=9)
    path = usd_io.write_gaussians_ply(tmp_path / "s.ply", splats)
    names = ply_property_names(1)
    raw = np.fromfile(path, dtype="<f4", offset=len(open(path, "rb").read().split(b"end_header\n")[0]) + len(b"end_header\n"))
    table = raw.reshape(4, len(names))
    column = {name: table[:, i] for i, name in enumerate(names)}
    np.testing.assert_allclose(column["opacity"], np.log(splats.opacities / (1 - splats.opacities)), rtol=1e-5)
    np.testing.assert_allclose(column["scale_1"], np.log(splats.scales[:, 1]), rtol=1e-6)
    np.testing.assert_array_equal(column["rot_0"], splats.orientations[:, 0])  # w first
    # f_rest_{c*3 + j} = SH coefficient j+1 of channel c (3 higher coefficients at degree 1).
    np.testing.assert_array_equal(column["f_rest_4"], splats.sh_coefficients[:, 2, 1])
    np.testing.assert_array_equal(column["f_rest_2"], splats.sh_coefficients[:, 3, 0])


def test_ply_round_trip_is_lossless(tmp_path):
    splats = random_splats(200, 3, seed=5)
    first = usd_io.write_gaussians_ply(tmp_path / "a.ply", splats)
    back = usd_io.read_gaussians_ply(first)
    for field in ("positions", "orientations", "sh_coefficients"):
        np.testing.assert_array_equal(getattr(back, field), getattr(splats, field), err_msg=field)
    # Linear scales/opacities go through the file's float32 log/logit: equal to rounding.
    np.testing.assert_allclose(back.scales, splats.scales, rtol=1e-6)
    np.testing.assert_allclose(back.opacities, splats.opacities, rtol=1e-6)
    # The file itself round-trips bit for bit: .ply -> numpy -> .ply.
    second = usd_io.write_gaussians_ply(tmp_path / "b.ply", back)
    assert first.read_bytes() == second.read_bytes()


def test_read_foreign_ply_with_extra_properties_and_unnormalised_rotations(tmp_path):
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3", "red"]
    rows = [[0.1, 0.2, 0.3, 1.0, 0.5, -0.5, 0.0, -3.0, -4.0, -5.0, 2.0, 0.0, 0.0, 0.0, 7.0]]
    path = tmp_path / "foreign.ply"
    header = ["ply", "format ascii 1.0", "comment made by a trainer", "element vertex 1"]
    header += [f"property float {name}" for name in names] + ["end_header"]
    path.write_text("\n".join(header) + "\n" + " ".join(map(str, rows[0])) + "\n")
    splats = usd_io.read_gaussians_ply(path)
    np.testing.assert_allclose(splats.orientations, [[1.0, 0.0, 0.0, 0.0]])
    np.testing.assert_allclose(splats.opacities, [0.5])
    np.testing.assert_allclose(splats.scales, np.exp([[-3.0, -4.0, -5.0]]), rtol=1e-6)
    assert splats.sh_degree == 0


def run_gsplat2usd(ply: Path, out: Path) -> None:
    result = subprocess.run(
        [str(GSPLAT2USD_PYTHON), "-m", "gsplat2USD", "-i", str(ply), "-o", str(out)],
        capture_output=True, text=True, timeout=300, env={"PATH": os.environ.get("PATH", ""), "HOME": os.environ.get("HOME", "/tmp")},
    )
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.skipif(not GSPLAT2USD_PYTHON.exists(), reason=f"gsplat2USD venv missing; build it with: {GSPLAT2USD_HOWTO}")
@pytest.mark.parametrize("degree", [1, 3])
def test_conventions_match_nvidia_gsplat2usd(tmp_path, degree):
    """Our .ply through NVIDIA's converter gives the same ParticleField3DGaussianSplat
    values as our own USD writer: same positions, orientations, scales, opacities, SH."""
    splats = random_splats(64, degree, seed=11 + degree)
    ply = usd_io.write_gaussians_ply(tmp_path / "splats.ply", splats)
    theirs_path = tmp_path / "theirs.usda"
    run_gsplat2usd(ply, theirs_path)
    ours_path = usd_io.write_gaussians(tmp_path / "gaussians.usdc", fps=FPS, garment=usd_io.read_gaussians_ply(ply))
    assert_no_validation_errors(ours_path)

    theirs_stage = Usd.Stage.Open(str(theirs_path))
    theirs_prim = theirs_stage.GetDefaultPrim()
    assert theirs_prim.IsA(UsdVol.ParticleField3DGaussianSplat)
    theirs = usd_io.splats.read_splat_prim(theirs_prim)
    ours_stage = Usd.Stage.Open(str(ours_path))
    ours = usd_io.splats.read_splat_prim(ours_stage.GetPrimAtPath(layout.GARMENT_SPLATS))

    np.testing.assert_array_equal(ours.positions, theirs.positions)
    np.testing.assert_allclose(ours.orientations, theirs.orientations, atol=1e-7)
    np.testing.assert_allclose(ours.scales, theirs.scales, rtol=1e-6)
    np.testing.assert_allclose(ours.opacities, theirs.opacities, rtol=1e-6)
    np.testing.assert_array_equal(ours.sh_coefficients, theirs.sh_coefficients)
    their_field = UsdVol.ParticleField3DGaussianSplat(theirs_prim)
    our_field = UsdVol.ParticleField3DGaussianSplat(ours_stage.GetPrimAtPath(layout.GARMENT_SPLATS))
    assert their_field.GetRadianceSphericalHarmonicsDegreeAttr().Get() == our_field.GetRadianceSphericalHarmonicsDegreeAttr().Get() == degree
    assert (their_field.GetRadianceSphericalHarmonicsCoefficientsAttr().GetMetadata("elementSize")
            == our_field.GetRadianceSphericalHarmonicsCoefficientsAttr().GetMetadata("elementSize"))
    # And both equal the arrays we started from (so neither side is consistently wrong).
    np.testing.assert_array_equal(theirs.sh_coefficients, splats.sh_coefficients)
    np.testing.assert_allclose(theirs.orientations, splats.orientations, atol=1e-7)
    np.testing.assert_allclose(theirs.scales, splats.scales, rtol=1e-6)
    np.testing.assert_allclose(theirs.opacities, splats.opacities, rtol=1e-6)


def test_ply_from_raw_optimiser_parameters_keeps_them_exactly(tmp_path):
    rng = np.random.default_rng(21)
    count = 50
    raw = dict(
        positions=rng.normal(size=(count, 3)).astype(np.float32),
        quaternions=rng.normal(size=(count, 4)).astype(np.float32) * 3,  # not unit, as trained
        log_scales=rng.uniform(-7, -1, (count, 3)).astype(np.float32),
        opacity_logits=rng.normal(0, 4, count).astype(np.float32),
        sh_coefficients=rng.normal(size=(count, 4, 3)).astype(np.float32),
    )
    path = usd_io.write_gaussians_ply(tmp_path / "raw.ply", usd_io.GaussianSplats.from_raw(**raw))
    names = ply_property_names(1)
    data = path.read_bytes()
    table = np.frombuffer(data[data.index(b"end_header\n") + len(b"end_header\n"):], "<f4").reshape(count, len(names))
    column = {name: table[:, i] for i, name in enumerate(names)}
    np.testing.assert_array_equal(column["opacity"], raw["opacity_logits"])
    np.testing.assert_array_equal(np.stack([column[f"scale_{i}"] for i in range(3)], 1), raw["log_scales"])
