import os
import subprocess
import sys
from pathlib import Path

import pytest
import warp as wp

wp.config.quiet = True

ROOT = Path(__file__).resolve().parents[2]


class StressProject:
    """A throwaway project with only the stress stage, driven through the real CLI."""

    def __init__(self, root: Path):
        self.root = root
        self.toml = root / "avatarbake.toml"
        self.out = root / "out"
        root.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, AVATARBAKE_STAGES="stages.stress",
                        PYTHONPATH=os.pathsep.join([str(ROOT)] + sys.path))

    def write(self, stress_table: str) -> None:
        self.toml.write_text(f'[project]\nname = "stress"\nout = "out"\n\n[stress]\n{stress_table}')

    def cli(self, *args, check=True, timeout=240):
        cmd = [sys.executable, "-m", "pipeline.cli", "-p", str(self.toml), *args]
        proc = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
        if check and proc.returncode != 0:
            raise AssertionError(f"{' '.join(args)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
        return proc


@pytest.fixture
def stress_project(tmp_path):
    return StressProject(tmp_path / "proj")
