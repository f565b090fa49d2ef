"""The throwaway test project driven through the real CLI (shared by the pipeline tests)."""
import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent

PROJECT = """\
[project]
name = "abtest"

[[motion]]
name = "walk"
source = "1"

[[motion]]
name = "run"
source = "3"
"""


class ABProject:
    """A throwaway project of test-only stages, driven through the real CLI."""

    def __init__(self, root: Path):
        self.root = root
        self.toml = root / "avatarbake.toml"
        self.out = root / "out"
        root.mkdir(parents=True, exist_ok=True)
        (root / "data.txt").write_text("1 2 3\n")
        self.extra = ""
        self.write()
        self.env = dict(os.environ, AVATARBAKE_STAGES="abtest_stages",
                        PYTHONPATH=os.pathsep.join([str(HERE)] + sys.path))

    def write(self, extra: str | None = None) -> None:
        if extra is not None:
            self.extra = extra
        self.toml.write_text(PROJECT + self.extra)

    def cli(self, *args, check=True, **kwargs):
        cmd = [sys.executable, "-m", "pipeline.cli", "-p", str(self.toml), *args]
        proc = subprocess.run(cmd, env=self.env, capture_output=True, text=True, timeout=120,
                              **kwargs)
        if check and proc.returncode != 0:
            raise AssertionError(f"{' '.join(args)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}")
        return proc

    def popen(self, *args):
        cmd = [sys.executable, "-m", "pipeline.cli", "-p", str(self.toml), *args]
        return subprocess.Popen(cmd, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, start_new_session=True)

    def last_build(self) -> dict:
        return json.loads((self.out / ".avatarbake" / "logs" / "last-build.json").read_text())

    def ran(self) -> set[str]:
        return {n for n, t in self.last_build()["tasks"].items() if t["action"] == "run"}

    def value(self, task_folder: str):
        return json.loads((self.out / task_folder / "value.json").read_text())["value"]
