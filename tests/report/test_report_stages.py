"""speed_error, peer and report through the CLI on a tiny capture (tests/stages/tiny_capture.py)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "stages"))
from tiny_capture import write_tiny_capture  # noqa: E402

# A fixed stage set (what the three stages under test need, and no more), so the test costs the
# same whatever else the project registers; the other report sections are covered on fake folders.
STAGES = ["stages.ingest", "stages.garment", "stages.fit_physics", "stages.simulate",
          "stages.speed_error", "stages.peer", "stages.report"]

PROJECT = """\
[project]
name = "tiny"

[fit_physics]
frames = 3
iterations = 1
dx = 0.05
substeps = 20
sensitivity = false

[simulate]
dx = 0.05
substeps = 20

[speed_error]
frames = 3
dxs = [0.1, 0.05]
substeps = [20]
samples = 2000

[peer]
frames = 2
samples = 2000
newton_iterations = 5

[[motion]]
name = "test"
source = "capture:test"
"""


def cli(project, *args):
    env = dict(os.environ, AVATARBAKE_STAGES=",".join(STAGES))
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(project), *args],
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("tinyreport")
    write_tiny_capture(root / "capture")
    (root / "avatarbake.toml").write_text(PROJECT)
    cli(root, "build", "-j", "2", "report")
    return root / "out"


@pytest.mark.slow
def test_speed_error_grid_marks_the_simulate_default(built):
    se = json.loads((built / "speed_error/speed_error.json").read_text())
    sim = json.loads((built / "simulate/test/avatarbake.provenance.json").read_text())["params"]
    assert se["default"] == {"dx": sim["dx"], "substeps": sim["substeps"], "from": "simulate[test] provenance"}
    grid = {(s["dx"], s["substeps"]) for s in se["settings"]}
    assert grid == {(0.1, 20), (0.05, 20)}
    (default,) = [s for s in se["settings"] if s["default"]]
    (finest,) = [s for s in se["settings"] if s["finest"]]
    assert (default["dx"], finest["dx"]) == (0.05, 0.05) and finest["cd_x1e3_vs_finest"] == 0.0
    for s in se["settings"]:
        assert s["success"] and s["s_per_frame"] > 0 and len(s["frame_s"]) == 2
        assert 0 <= s["cd_x1e3_vs_gt"] < 50 and 0 <= s["fscore_vs_gt"] <= 100
        assert min(s["substeps_taken"]) >= s["substeps"]
    coarse = next(s for s in se["settings"] if s["dx"] == 0.1)
    assert coarse["cd_x1e3_vs_finest"] > 0 and coarse["grid_nodes"] < default["grid_nodes"]


@pytest.mark.slow
def test_peer_runs_newton_default_and_our_dense_grid(built):
    from stages.capture.groundtruth_newton import DEFAULT_MATERIAL

    peer = json.loads((built / "peer/peer.json").read_text())
    rows = {r["name"]: r for r in peer["rows"]}
    assert set(rows) == {"newton_vbd", "ours_dense", "ours_moving_box"}
    assert rows["newton_vbd"]["material"] == DEFAULT_MATERIAL
    for r in rows.values():
        assert r["ok"], r
        assert r["s_per_frame"] > 0 and 0 <= r["cd_x1e3"] < 50 and 0 <= r["fscore"] <= 100
    dense, box = rows["ours_dense"], rows["ours_moving_box"]
    assert dense["grid_nodes"] > box["grid_nodes"]          # the fixed cube covers the whole scene
    assert dense["dx"] == box["dx"] == 0.05
    lo, hi = dense["box"]
    assert max(h - l for l, h in zip(lo, hi)) == pytest.approx(min(h - l for l, h in zip(lo, hi)))  # a cube
    sim = json.loads((built / "simulate/test/avatarbake.provenance.json").read_text())
    assert box["frame_s"] == sim["info"]["frame_s"][:1]


@pytest.mark.slow
def test_report_of_the_tiny_build(built):
    report = json.loads((built / "report/report.json").read_text())
    assert set(report["missing"]) == {"eval_physics", "eval_appearance", "stress", "render"}
    assert report["speed_error"]["settings"] == json.loads((built / "speed_error/speed_error.json").read_text())["settings"]
    assert report["peer"]["rows"][0]["name"] == "newton_vbd"
    tasks = {s["task"]: s for s in report["stages"]}
    assert {"ingest", "fit_physics", "simulate[test]", "speed_error", "peer"} <= set(tasks)
    for task, row in tasks.items():
        folder = built / (task.replace("[", "/").rstrip("]"))
        assert row["wall_s"] == json.loads((folder / "avatarbake.provenance.json").read_text())["wall_s"]
    assert report["overlays"] and (built / "report" / report["overlays"][0]["src"]).is_file()
    prov = json.loads((built / "report/avatarbake.provenance.json").read_text())
    assert prov["info"]["index"].endswith("report/index.html")


@pytest.mark.slow
def test_tiny_report_in_headless_chromium(built, tmp_path):
    from cdp import find_chromium

    if find_chromium() is None:
        pytest.skip("chromium not installed (Debian: apt-get install -y chromium)")
    from test_report_browser import check_page

    check_page(built / "report" / "index.html", tmp_path / "tiny_report.png")
