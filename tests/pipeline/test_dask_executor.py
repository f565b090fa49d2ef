"""The Dask executor on a LocalCluster of 2 workers: same results, retries, clear errors."""
import json
import os
import signal
import time

import pytest

pytest.importorskip("distributed", reason="the [farm] extra (dask[distributed]) is installed by make test")


def _outputs(out):
    """Every published output file's bytes, keyed by path (provenance files excluded)."""
    result = {}
    for path in sorted(out.rglob("*")):
        if path.is_file() and ".avatarbake" not in path.parts and ".tmp-" not in str(path) \
                and path.name != "avatarbake.provenance.json":
            result[str(path.relative_to(out))] = path.read_bytes()
    return result


@pytest.mark.slow
def test_dask_build_equals_local_build(abproject, tmp_path):
    from abproject import ABProject

    abproject.cli("build", "-j", "2")
    local = _outputs(abproject.out)
    other = ABProject(tmp_path / "dask_proj")
    proc = other.cli("build", "--executor", "dask", "-j", "2")
    assert other.ran() == set(json.loads((abproject.out / ".avatarbake/logs/last-build.json")
                                         .read_text())["tasks"])
    assert _outputs(other.out) == local
    assert other.last_build()["executor"] == "dask"
    assert "built 14 stage(s)" in proc.stdout


@pytest.mark.slow
def test_killed_worker_task_is_retried_and_published_once(abproject, tmp_path):
    abproject.cli("build")
    marker = tmp_path / "started"
    abproject.env["ABTEST_STARTED"] = str(marker)
    abproject.write("[slow]\nseconds = 4.0\n")
    proc = abproject.popen("build", "--executor", "dask", "-j", "2")
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and not (marker.exists() and marker.read_text().strip()):
        time.sleep(0.05)
    first_pid = int(marker.read_text().split()[0])
    os.kill(first_pid, signal.SIGKILL)                 # the Dask worker running `slow`
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 0, err
    pids = marker.read_text().split()
    assert len(pids) == 2 and pids[0] != pids[1]       # retried in another worker process
    manifest = json.loads((abproject.out / "slow" / "avatarbake.provenance.json").read_text())
    assert manifest["params"] == {"seconds": 4.0}
    assert json.loads((abproject.out / "slow" / "value.json").read_text())["value"] == 6
    assert not [p for p in abproject.out.iterdir() if ".tmp-" in p.name]
    assert abproject.ran() == {"slow"}


def test_unreachable_scheduler_is_a_clear_error(abproject):
    proc = abproject.cli("build", "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9",
                         check=False)
    assert proc.returncode == 2
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in proc.stderr
    published = [p for p in abproject.out.iterdir() if p.name != ".avatarbake"] \
        if abproject.out.exists() else []
    assert published == []
    assert not (abproject.out / ".avatarbake" / "store").exists()
