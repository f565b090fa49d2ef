"""Seeded random damage of the tiny capture (capture_fuzz.py): nothing crashes, nothing outside
the capture is read, every refusal names a file, and through the real CLI a refused capture
exits 2 and leaves the earlier build's outputs byte-identical."""
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import capture_fuzz  # noqa: E402

DAMAGES = 200


def test_two_hundred_damages_are_refused_or_harmless(pristine_capture, tmp_path):
    result = capture_fuzz.fuzz(pristine_capture, tmp_path, DAMAGES, seed=0)
    crashes = [c for c in result["cases"] if c["outcome"] == "crash"]
    assert not crashes, "\n".join(f"{c['file']}: {c['what']}: {c.get('message')}" for c in crashes[:10])
    assert result["counts"]["read_outside"] == 0
    assert result["counts"]["refused"] + result["counts"]["accepted"] == DAMAGES
    # a shortened or missing file can never be a valid capture
    for case in result["cases"]:
        if case["kind"] == "truncate" or (case["kind"] == "delete_file" and case["file"] != "garment/uv.npy"):
            assert case["outcome"] == "refused", case
    assert all(result["by_kind"][kind]["refused"] > 0 for kind in capture_fuzz.DAMAGES)


def _snapshot(out: Path) -> dict:
    """Digest of every published output and cache entry (not the build's logs or stat cache)."""
    files = {}
    for path in sorted(out.rglob("*")):
        rel = path.relative_to(out).as_posix()
        if path.is_file() and not rel.startswith((".avatarbake/logs", ".avatarbake/statcache", ".avatarbake/lock")):
            files[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return files


@pytest.mark.slow
def test_a_damaged_capture_exits_2_and_leaves_the_last_build_intact(pristine_capture, tmp_path):
    project = tmp_path / "proj"
    shutil.copytree(pristine_capture, project / "capture")
    (project / "avatarbake.toml").write_text('[project]\nname = "fuzz"\n[capture]\npath = "capture"\n')
    env = {k: v for k, v in os.environ.items() if k != "AVATARBAKE_STAGES"}

    def build():
        return subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(project), "build", "ingest"],
                              capture_output=True, text=True, env=env, timeout=300)

    assert build().returncode == 0
    before = _snapshot(project / "out")
    refused = 0
    for i in range(40):          # the first five damages the ingest refuses
        trial = tmp_path / f"trial-{i}"
        shutil.copytree(pristine_capture, trial)
        case = capture_fuzz.damage(trial, np.random.default_rng((1, i)), tmp_path / capture_fuzz.SENTINEL)
        scratch_out = tmp_path / f"trial-out-{i}"
        scratch_out.mkdir()
        try:
            capture_fuzz.ingest(trial, scratch_out)
            continue                                       # harmless: nothing to refuse
        except Exception:  # noqa: BLE001 - the CLI run below says what a user sees
            pass
        shutil.rmtree(project / "capture")
        shutil.copytree(trial, project / "capture")
        proc = build()
        assert proc.returncode == 2, (case, proc.stderr)
        assert "Traceback" not in proc.stderr and capture_fuzz.names_a_file(proc.stderr, trial), (case, proc.stderr)
        assert _snapshot(project / "out") == before, case
        refused += 1
        if refused == 5:
            break
    assert refused == 5
