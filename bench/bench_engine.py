"""Make semantics, measured: first build, no-op rebuild, one-parameter change, touch.

Runs the real CLI on the 14-task test project (tests/pipeline/abtest_stages.py) and writes
bench/results/engine-cpu.json. Medians of 5 runs.
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchmeta  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STAGES = ROOT / "tests" / "pipeline"


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        proj = Path(tmp)
        (proj / "data.txt").write_text("1 2 3\n")
        toml = proj / "avatarbake.toml"
        base = '[[motion]]\nname = "walk"\nsource = "1"\n[[motion]]\nname = "run"\nsource = "3"\n'
        toml.write_text(base)
        env = dict(os.environ, AVATARBAKE_STAGES="abtest_stages",
                   PYTHONPATH=os.pathsep.join([str(STAGES), str(ROOT)]))

        def cli(*args):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(toml), *args],
                           env=env, check=True, capture_output=True)
            return time.perf_counter() - t0

        def ran():
            log = json.loads((proj / "out/.avatarbake/logs/last-build.json").read_text())
            return sorted(n for n, t in log["tasks"].items() if t["action"] == "run")

        first = cli("build", "-j", "2")
        noop = [cli("build") for _ in range(5)]
        changed = []
        for offset in range(1, 4):
            toml.write_text(base + f"[double]\noffset = {offset}\n")
            changed.append(cli("build"))
        reran = ran()
        touch = []
        for _ in range(3):
            os.utime(proj / "data.txt")
            touch.append(cli("build"))
        record = dict(benchmeta.machine("cpu"), benchmark="engine", tasks=14,
                      first_build_s=round(first, 3),
                      noop_rebuild_s_median=round(statistics.median(noop), 3),
                      one_param_change_s_median=round(statistics.median(changed), 3),
                      one_param_change_reran=reran,
                      touch_rebuild_s_median=round(statistics.median(touch), 3))
    path = benchmeta.write("engine-cpu", record)
    print(json.dumps(record, indent=2))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
