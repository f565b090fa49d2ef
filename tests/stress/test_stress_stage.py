"""The `stress` stage runs the suite through the engine and publishes stress.json."""
import json


def test_stage_writes_stress_json_through_the_engine(stress_project):
    stress_project.write('cases = ["garment_inside", "one_substep"]\nframes = 2\n')
    proc = stress_project.cli("build")
    report = json.loads((stress_project.out / "stress" / "stress.json").read_text())
    assert [c["name"] for c in report["cases"]] == ["garment_inside", "one_substep"]
    assert report["success_rate"] == 1.0, report["failed_cases"]
    for case in report["cases"]:
        assert case["ok"] and case["frames"] == 2 and len(case["substeps_taken"]) == 2
        assert case["failed_frame"] is None and case["reason"] == ""
        for key in ("max_edge_stretch", "max_depth_m", "wall_s"):
            assert case[key] is not None
    assert report["settings"]["scale"] == "ci" and report["settings"]["frames"] == 2
    assert report["settings"]["dx"] == 0.05
    again = stress_project.cli("build")
    assert "up to date" in again.stdout, proc.stdout  # cached: nothing re-runs


def test_stage_rejects_unknown_case(stress_project):
    stress_project.write('cases = ["nope"]\n')
    proc = stress_project.cli("build", check=False)
    assert proc.returncode == 2
    assert "nope" in proc.stderr + proc.stdout


def test_stress_json_mode_prints_only_json_and_an_unknown_case_is_a_usage_error():
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "stress", "--json", "--case", "jump"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)                 # nothing but the JSON on stdout
    assert [c["name"] for c in report["cases"]] == ["jump"]
    bad = subprocess.run([sys.executable, "-m", "pipeline.cli", "stress", "--case", "nope"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown case 'nope'" in bad.stderr and "Traceback" not in bad.stderr
