"""End-to-end tests of the engine through the real `avatarbake` CLI on test-only stages."""
import os
import signal
import time
from pathlib import Path

import pytest

ALL_TASKS = {"source", "double", "square", "shift", "negate", "half", "scale[walk]", "scale[run]",
             "total", "combine", "summary", "slow", "flaky", "after_flaky"}


def wait_for(predicate, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_first_build_then_noop(abproject):
    abproject.cli("build", "-j", "2")
    assert abproject.ran() == ALL_TASKS
    # source=6, double=12, square=144, shift=7, negate=-7, half=-4, scale=14,42, total=56
    assert (abproject.out / "summary" / "summary.txt").read_text() == "total=196.0\n"
    again = abproject.cli("build")
    assert "everything is up to date (14 stages)" in again.stdout
    plan = abproject.cli("build", "--dry-run").stdout
    assert "everything is up to date" in plan


def test_changed_parameter_reruns_exactly_downstream(abproject):
    abproject.cli("build")
    abproject.write("[double]\noffset = 1\n")
    plan = abproject.cli("build", "--dry-run").stdout
    assert "double" in plan and "parameter offset changed (0 -> 1)" in plan
    abproject.cli("build")
    assert abproject.ran() == {"double", "square", "combine", "summary"}
    assert abproject.value("square") == 13 * 13


def test_changed_motion_parameter_reruns_fan_out_and_downstream(abproject):
    abproject.cli("build")
    abproject.write("[scale]\nfactor = 3\n")
    abproject.cli("build")
    assert abproject.ran() == {"scale[walk]", "scale[run]", "total", "combine", "summary"}


def test_touch_without_change_reruns_nothing(abproject):
    abproject.cli("build")
    data = abproject.root / "data.txt"
    later = time.time() + 5
    os.utime(data, (later, later))
    assert "everything is up to date" in abproject.cli("build").stdout


def test_changed_input_content_is_named(abproject):
    abproject.cli("build")
    (abproject.root / "data.txt").write_text("1 2 4\n")
    plan = abproject.cli("build", "--dry-run").stdout
    assert "source" in plan and "input data changed" in plan
    abproject.cli("build")
    assert "source" in abproject.ran()


def test_unchanged_output_stops_the_cascade(abproject):
    """An upstream that reruns but writes the same bytes does not rebuild downstream."""
    abproject.cli("build")
    (abproject.root / "data.txt").write_text("3 3\n")   # same sum, different content
    abproject.cli("build")
    assert abproject.ran() == {"source"}


def test_deleted_output_reruns_only_its_stage(abproject):
    abproject.cli("build")
    (abproject.out / "half" / "value.json").unlink()
    plan = abproject.cli("build", "--dry-run").stdout
    assert "output missing: value.json" in plan
    # With its cache entry gone too, the stage itself must rerun, and only it.
    import shutil
    shutil.rmtree(abproject.out / ".avatarbake" / "store" / "half")
    abproject.cli("build")
    assert abproject.ran() == {"half"}
    assert abproject.value("half") == -4


def test_deleted_output_is_restored_from_cache_without_running(abproject):
    abproject.cli("build")
    import shutil
    shutil.rmtree(abproject.out / "negate")
    proc = abproject.cli("build")
    assert abproject.ran() == set()
    assert "restored negate" in proc.stderr
    assert abproject.value("negate") == -7


def test_switching_a_parameter_back_comes_from_cache(abproject):
    abproject.cli("build")
    abproject.write("[double]\noffset = 5\n")
    abproject.cli("build")
    abproject.write("")
    abproject.cli("build")
    assert abproject.ran() == set()
    assert abproject.value("square") == 144


def test_published_outputs_never_share_storage_with_the_cache(abproject):
    abproject.cli("build")
    for published in (abproject.out / "double" / "value.json", abproject.out / "scale" / "walk" / "value.json"):
        assert published.stat().st_nlink == 1
    entry = next((abproject.out / ".avatarbake" / "store" / "double").iterdir()) / "value.json"
    assert entry.stat().st_ino != (abproject.out / "double" / "value.json").stat().st_ino


def test_edited_output_stops_the_build_and_is_kept(abproject):
    abproject.cli("build")
    target = abproject.out / "double" / "value.json"
    target.write_text('{"value": 999}')
    plan = abproject.cli("build", "--dry-run").stdout
    assert "edited   double" in plan and "double/value.json changed since the build wrote it" in plan
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2, proc.stderr
    assert str(target) in proc.stderr and "--discard-edits" in proc.stderr and "overrides" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert target.read_text() == '{"value": 999}'          # nothing replaced, nothing ran
    assert abproject.cli("status", check=False).returncode == 1
    entry = next((abproject.out / ".avatarbake" / "store" / "double").iterdir()) / "value.json"
    assert '"value": 12' in entry.read_text()                # the cache never saw the edit


def test_discard_edits_sets_the_edit_aside_and_restores(abproject):
    abproject.cli("build")
    (abproject.out / "double" / "value.json").write_text('{"value": 999}')
    (abproject.out / "negate" / "notes.txt").write_text("mine\n")    # an added file is an edit too
    (abproject.out / "half" / ".DS_Store").write_bytes(b"\0")          # a file browser's is not
    assert abproject.cli("build", check=False).returncode == 2
    abproject.cli("build", "--discard-edits")
    assert abproject.ran() == set()                           # restored from the cache, no cascade
    assert abproject.value("double") == 12
    assert not (abproject.out / "negate" / "notes.txt").exists()
    aside = list((abproject.out / ".avatarbake" / "discarded").glob("*/double/value.json"))
    assert len(aside) == 1 and aside[0].read_text() == '{"value": 999}'
    assert list((abproject.out / ".avatarbake" / "discarded").glob("*/negate/notes.txt"))
    assert "everything is up to date" in abproject.cli("build").stdout


def flip_byte_keeping_mtime(path):
    st = path.stat()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_verify_finds_damage_that_keeps_size_and_mtime(abproject):
    abproject.cli("build")
    assert abproject.cli("verify").stdout.startswith("ok: ")
    published = abproject.out / "square" / "value.json"
    flip_byte_keeping_mtime(published)
    proc = abproject.cli("verify", check=False)
    assert proc.returncode == 1 and f"{published}: published output of square: content differs" in proc.stdout
    entry = next((abproject.out / ".avatarbake" / "store" / "half").iterdir()) / "value.json"
    flip_byte_keeping_mtime(entry)
    proc = abproject.cli("verify", check=False)
    assert f"{entry}: cache entry of half: content differs" in proc.stdout


def test_a_damaged_cache_entry_is_never_restored(abproject):
    abproject.cli("build")
    entry = next((abproject.out / ".avatarbake" / "store" / "half").iterdir()) / "value.json"
    flip_byte_keeping_mtime(entry)
    import shutil
    shutil.rmtree(abproject.out / "half")
    abproject.cli("build")
    assert abproject.ran() == {"half"}                       # rebuilt, not restored from damage
    assert abproject.value("half") == -4
    assert abproject.cli("verify").returncode == 0           # the rerun replaced the entry


def test_force_reruns_named_stage(abproject):
    abproject.cli("build")
    abproject.cli("build", "--force", "negate")
    assert abproject.ran() == {"negate"}
    abproject.cli("build", "--force", "scale[run]")
    assert abproject.ran() == {"scale[run]"}


def test_targets_build_only_what_they_need(abproject):
    abproject.cli("build", "total")
    assert abproject.ran() == {"source", "shift", "scale[walk]", "scale[run]", "total"}
    assert not (abproject.out / "summary").exists()


def test_failing_stage_exits_nonzero_and_keeps_upstream(abproject):
    abproject.write("[flaky]\nfail = true\n")
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 1
    assert "flaky" in proc.stderr and "flaky was told to fail" in proc.stderr
    log = abproject.last_build()["tasks"]
    assert log["flaky"]["status"] == "failed"
    assert log["after_flaky"]["status"] == "skipped"
    assert not (abproject.out / "flaky").exists()            # no half-written output
    assert (abproject.out / "source" / "value.json").exists()  # upstream kept
    # With -k the independent branches finish; fixing the stage rebuilds only what is missing.
    abproject.write("[flaky]\nfail = false\n")
    abproject.cli("build")
    assert "flaky" in abproject.ran() and "source" not in abproject.ran()


def test_sigkill_mid_stage_leaves_old_output_and_rebuild_runs_only_it(abproject, tmp_path):
    abproject.cli("build")
    marker = tmp_path / "started"
    abproject.env["ABTEST_STARTED"] = str(marker)
    abproject.write("[slow]\nseconds = 30.0\n")
    proc = abproject.popen("build")
    assert wait_for(lambda: marker.exists() and marker.read_text().strip())
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    published = abproject.out / "slow"
    manifest = (published / "avatarbake.provenance.json").read_text()
    assert '"seconds": 0.0' in manifest          # still the previous build's output, whole
    assert sorted(p.name for p in published.iterdir()) == [
        "avatarbake.provenance.json", "partial.bin", "value.json"]
    hidden = [p for p in abproject.out.iterdir() if ".tmp-" in p.name]
    assert hidden and all(p.name.startswith(".") for p in hidden)   # the killed run's scratch
    abproject.write("[slow]\nseconds = 0.2\n")
    plan = abproject.cli("build", "--dry-run").stdout
    assert [l.split()[1] for l in plan.splitlines() if l.startswith("run")] == ["slow"]
    abproject.cli("build")
    assert abproject.ran() == {"slow"}
    assert not [p for p in abproject.out.iterdir() if ".tmp-" in p.name]   # scratch cleaned


def test_sigkill_of_the_worker_is_reported_as_that_stage_failing(abproject, tmp_path):
    marker = tmp_path / "started"
    abproject.env["ABTEST_STARTED"] = str(marker)
    abproject.write("[slow]\nseconds = 30.0\n")
    proc = abproject.popen("build", "-j", "2")
    assert wait_for(lambda: marker.exists() and marker.read_text().strip())
    os.kill(int(marker.read_text().split()[0]), signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "slow" in err and "SIGKILL" in err
    assert not (abproject.out / "slow").exists()


def test_concurrent_build_refuses_then_waits(abproject, tmp_path):
    marker = tmp_path / "started"
    abproject.env["ABTEST_STARTED"] = str(marker)
    abproject.write("[slow]\nseconds = 3.0\n")
    first = abproject.popen("build")
    assert wait_for(lambda: marker.exists() and marker.read_text().strip())
    second = abproject.cli("build", check=False)
    assert second.returncode == 3
    assert "another avatarbake build is running" in second.stderr
    third = abproject.cli("build", "--wait", "60")
    first.communicate(timeout=60)
    assert first.returncode == 0
    assert third.returncode == 0


def test_unknown_and_mistyped_keys_name_file_and_line(abproject):
    abproject.write("[double]\nofset = 1\n")
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2
    assert f"{abproject.toml}:12: unknown key 'ofset'" in proc.stderr
    abproject.write("[double]\noffset = \"one\"\n")
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and ":12: 'offset' must be int" in proc.stderr
    abproject.write("[nosuchstage]\nx = 1\n")
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and "unknown table [nosuchstage]" in proc.stderr


@pytest.mark.parametrize("path, problem", [
    ("../outside.txt", "outside"),
    ("/etc/hostname", "absolute path"),
])
def test_input_paths_cannot_escape_the_project(abproject, path, problem):
    (abproject.root.parent / "outside.txt").write_text("5")
    abproject.write(f'[source]\npath = "{path}"\n')
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and problem in proc.stderr


def test_symlink_pointing_outside_is_refused(abproject):
    secret = abproject.root.parent / "secret.txt"
    secret.write_text("42")
    (abproject.root / "link.txt").symlink_to(secret)
    abproject.write('[source]\npath = "link.txt"\n')
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and "outside" in proc.stderr
    folder = abproject.root / "folder"
    folder.mkdir()
    (folder / "data.txt").symlink_to(secret)
    abproject.write('[source]\npath = "folder"\n')
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and "symlink" in proc.stderr


def test_motion_names_cannot_build_paths(abproject):
    abproject.toml.write_text('[[motion]]\nname = "../../evil"\n')
    proc = abproject.cli("build", check=False)
    assert proc.returncode == 2 and "motion name" in proc.stderr


def test_provenance_recorded_beside_outputs(abproject):
    import json

    abproject.cli("build", "square")
    manifest = json.loads((abproject.out / "square" / "avatarbake.provenance.json").read_text())
    assert manifest["stage"] == "square" and len(manifest["key"]) == 64
    assert manifest["params"] == {"offset": 0}
    assert set(manifest["input_digests"]) == {"x"}
    assert manifest["tool_version"] and manifest["git_rev"]
    assert manifest["outputs"]["value.json"]


def test_status_graph_and_clean(abproject):
    abproject.cli("build", "double")
    partial = abproject.cli("status", check=False)
    assert partial.returncode == 1                    # something is out of date, like make -q
    assert "up to date" in partial.stdout and "run" in partial.stdout
    abproject.cli("build")
    status = abproject.cli("status")
    assert status.returncode == 0 and all("up to date" in line for line in status.stdout.splitlines())
    dot = abproject.cli("graph").stdout
    assert '"source" -> "double";' in dot and '"scale[walk]" -> "total";' in dot
    mermaid = abproject.cli("graph", "--format", "mermaid").stdout
    assert mermaid.startswith("graph LR") and "-->" in mermaid
    abproject.cli("clean", "double")
    assert not (abproject.out / "double").exists() and (abproject.out / "source").exists()
    abproject.cli("clean", "--cache")
    assert not (abproject.out / ".avatarbake" / "store" / "double").exists() or \
        not any((abproject.out / ".avatarbake" / "store" / "double").iterdir())


def test_help_explains(abproject):
    top = abproject.cli("--help").stdout
    assert "Exit codes" in top and "build" in top and "graph" in top
    build = abproject.cli("build", "--help").stdout
    assert "--dry-run" in build and "--force" in build and "-j, --jobs" in build


@pytest.mark.slow
def test_a_long_stage_reports_progress_without_a_terminal(abproject):
    """A farm log or CI has no TTY: a running stage still gets a line at least every 10 s,
    with its percent, what it is doing and the time left."""
    abproject.write("[slow]\nseconds = 12.0\n")
    proc = abproject.cli("build", "slow")
    beats = [l for l in proc.stderr.splitlines() if l.strip().startswith("slow ") and "% sleeping" in l]
    assert beats, proc.stderr
    assert all(" left (running " in l for l in beats), beats
