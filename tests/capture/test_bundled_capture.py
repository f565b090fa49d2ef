"""The committed demo capture is valid, ingests, and a corrupted copy fails with its own message."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

CAPTURE = Path(__file__).resolve().parents[2] / "examples" / "demo" / "capture"


def check(path):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "check-capture", str(path)],
                          capture_output=True, text=True, timeout=300)


def test_bundled_capture_is_valid_and_describes_itself():
    from stages.capture import load_capture

    proc = check(CAPTURE)
    assert proc.returncode == 0, proc.stderr
    cap = load_capture(CAPTURE)
    assert [c.name for c in cap.clips] == ["train", "test"]
    assert min(c.end - c.start + 1 for c in cap.clips) >= 40
    assert len(cap.cameras) >= 8 and 1000 <= cap.garment_frames.shape[1] <= 2000
    assert cap.body_rig is not None and cap.body_rig.num_joints >= 20
    # Ground-truth dynamics: the garment moves between frames (it is simulated, not static).
    assert np.abs(cap.garment_frames[-1] - cap.garment_frames[cap.clips[1].start]).max() > 0.01
    size = sum(p.stat().st_size for p in CAPTURE.rglob("*") if p.is_file())
    assert size <= 8 * 1024 * 1024


def test_corrupted_copy_of_bundled_capture_names_file_and_problem(tmp_path):
    bad = tmp_path / "capture"
    shutil.copytree(CAPTURE, bad)
    ply = bad / "garment" / "000007.ply"
    ply.write_bytes(ply.read_bytes()[: ply.stat().st_size // 2])
    (bad / "images" / "cam03" / "000012.png").unlink()
    proc = check(bad)
    assert proc.returncode == 2
    assert "000007.ply" in proc.stderr and "000012.png" in proc.stderr
