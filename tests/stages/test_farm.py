"""Batch bakes and sweeps on a 2-worker Dask LocalCluster equal the local executor's."""
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from tiny_capture import QUICK_APPEARANCE, cli, write_tiny_capture  # noqa: E402

PROJECT = """\
[project]
name = "farm"

[fit_physics]
frames = 3
iterations = 1
dx = 0.05
substeps = 20
sensitivity = false

[simulate]
dx = 0.05
substeps = 20
max_frames = 3

[[motion]]
name = "test"
source = "capture:test"

[[motion]]
name = "again"
source = "capture:train"
""" + QUICK_APPEARANCE


@pytest.fixture(scope="module")
def projects(tmp_path_factory):
    root = tmp_path_factory.mktemp("farm")
    local, dask = root / "local", root / "dask"
    local.mkdir()
    write_tiny_capture(local / "capture")
    (local / "avatarbake.toml").write_text(PROJECT)
    shutil.copytree(local, dask)
    return local, dask


@pytest.mark.slow
def test_batch_bake_on_local_cluster_equals_local(projects):
    import usd_io

    local, dask = projects
    cli(local, "bake-batch", "-j", "2")
    cli(dask, "bake-batch", "--executor", "dask", "-j", "2")
    for motion in ("test", "again"):
        a = usd_io.read_baked_garment(local / "out" / "bake" / motion / "shot.usda")
        b = usd_io.read_baked_garment(dask / "out" / "bake" / motion / "shot.usda")
        assert np.array_equal(a.time_codes, b.time_codes)
        assert np.abs(np.asarray(a.points) - np.asarray(b.points)).max() <= 1e-6
        # Bytes differ only in provenance: keys hash upstream outputs that record wall times
        # (fit.json's wall_s), so the arrays are what must agree.
        assert np.abs(np.asarray(a.normals) - np.asarray(b.normals)).max() <= 1e-6
    # Adding a motion rebuilds only the new one.
    (local / "avatarbake.toml").write_text(PROJECT + '\n[[motion]]\nname = "third"\nsource = "capture:test"\n')
    cli(local, "bake-batch")
    log = json.loads((local / "out/.avatarbake/logs/last-build.json").read_text())
    ran = sorted(n for n, t in log["tasks"].items() if t["action"] == "run")
    assert ran == ["bake[third]", "render[third]", "simulate[third]"]


@pytest.mark.slow
def test_sweep_on_local_cluster_equals_local(projects):
    local, dask = projects
    args = ["sweep", "--param", "youngs_modulus=3e5,1e6", "--param", "density=300", "--frames", "3",
            "--dx", "0.05", "--batch-size", "1"]
    cli(local, *args, "-o", str(local / "sweep.json"))
    cli(dask, *args, "--executor", "dask", "-j", "2", "-o", str(dask / "sweep.json"))
    a = json.loads((local / "sweep.json").read_text())
    b = json.loads((dask / "sweep.json").read_text())
    assert a["variants"] == b["variants"] == 2 and b["executor"] == "dask"
    for ra, rb in zip(a["results"], b["results"]):
        assert ra["variant"] == rb["variant"] and ra["ok"] and rb["ok"]
        assert ra["final_positions_checksum"] == pytest.approx(rb["final_positions_checksum"], rel=1e-6)
