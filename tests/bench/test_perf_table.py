"""The README's GPU table is the one bench/perf_table.py makes from bench/results (no drift)."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_readme_table_matches_result_files():
    env = {k: v for k, v in os.environ.items() if k != "BENCH_RESULTS"}
    run = subprocess.run([sys.executable, "bench/perf_table.py", "--check"], cwd=ROOT, env=env,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr


def test_table_has_a_row_per_gpu_result_file():
    sys.path.insert(0, str(ROOT / "bench"))
    import perf_table

    text = "\n".join(perf_table.rows())
    for path in (ROOT / "bench" / "results").glob("gpu-*.json"):
        if "tiny" not in path.name:
            assert f"`{path.name}`" in text
