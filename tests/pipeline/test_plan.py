"""Planner unit tests: key stability, change reasons, config validation."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import ConfigError, PathEscapeError, load_project, resolve_inside
from pipeline.plan import Task, compute_key, expand

HERE = Path(__file__).resolve().parent


def _task(params):
    from dataclasses import make_dataclass

    P = make_dataclass("P", [(k, type(v)) for k, v in params.items()], frozen=True)
    return Task(name="t", stage="t", motion={"name": "m", "source": "x"}, params=P(**params))


KEY_SNIPPET = """
import json, sys
sys.path.insert(0, {here!r})
from test_plan import _task
from pipeline.plan import compute_key
params, inputs = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(compute_key(_task(params), 3, inputs))
"""


def test_key_is_stable_across_processes_and_dict_orders():
    params = {"dx": 0.02, "substeps": 100, "device": "cpu", "frames": [0, 24]}
    inputs = {"capture": "a" * 64, "rig": "b" * 64}
    here = compute_key(_task(params), 3, inputs)
    reordered_params = dict(reversed(list(params.items())))
    reordered_inputs = dict(reversed(list(inputs.items())))
    assert compute_key(_task(reordered_params), 3, reordered_inputs) == here
    for seed in ("0", "12345"):
        out = subprocess.run(
            [sys.executable, "-c", KEY_SNIPPET.format(here=str(HERE)),
             json.dumps(reordered_params), json.dumps(reordered_inputs)],
            capture_output=True, text=True, check=True, env={"PYTHONHASHSEED": seed, "PATH": ""},
            cwd=str(HERE.parent.parent))
        assert out.stdout.strip() == here


@pytest.mark.parametrize("change", ["param", "version", "input", "motion"])
def test_key_changes_with_each_ingredient(change):
    params = {"dx": 0.02}
    inputs = {"capture": "a" * 64}
    base = compute_key(_task(params), 1, inputs)
    task, version = _task(params), 1
    if change == "param":
        task = _task({"dx": 0.01})
    elif change == "version":
        version = 2
    elif change == "input":
        inputs = {"capture": "c" * 64}
    else:
        task.motion = {"name": "m", "source": "y"}
    assert compute_key(task, version, inputs) != base


def test_int_and_float_params_of_same_value_hash_the_same_after_coercion(abstages, tmp_path):
    (tmp_path / "data.txt").write_text("1")
    (tmp_path / "avatarbake.toml").write_text("[scale]\nfactor = 2\n")
    a = load_project(tmp_path / "avatarbake.toml", abstages)
    (tmp_path / "avatarbake.toml").write_text("[scale]\nfactor = 2.0\n")
    b = load_project(tmp_path / "avatarbake.toml", abstages)
    assert a.params["scale"] == b.params["scale"]
    assert isinstance(a.params["scale"].factor, float)


def test_expand_orders_tasks_and_fans_out(abstages, tmp_path):
    (tmp_path / "data.txt").write_text("1")
    (tmp_path / "avatarbake.toml").write_text('[[motion]]\nname = "a"\n[[motion]]\nname = "b"\n')
    tasks = expand(load_project(tmp_path, abstages))
    order = list(tasks)
    assert {"scale[a]", "scale[b]"} <= set(order)
    for name, task in tasks.items():
        for up in task.upstream.values():
            assert order.index(up) < order.index(name)
    assert set(tasks["total"].upstream.values()) == {"scale[a]", "scale[b]"}


def test_resolve_inside(tmp_path):
    (tmp_path / "sub").mkdir()
    assert resolve_inside(tmp_path, "sub", "x") == (tmp_path / "sub").resolve()
    with pytest.raises(PathEscapeError):
        resolve_inside(tmp_path, "sub/../../x", "x")
    with pytest.raises(PathEscapeError):
        resolve_inside(tmp_path, "/tmp", "x")


def test_out_may_not_contain_the_project(abstages, tmp_path):
    (tmp_path / "avatarbake.toml").write_text('[project]\nout = ".."\n')
    with pytest.raises(ConfigError, match="must not be the project"):
        load_project(tmp_path, abstages)


def test_no_pickle_is_ever_loaded():
    """Every numpy load in our code passes allow_pickle=False; nothing unpickles."""
    root = HERE.parent.parent
    offenders = []
    for folder in ("pipeline", "stages", "usd_io", "solver"):
        for path in (root / folder).rglob("*.py"):
            text = path.read_text()
            for lineno, line in enumerate(text.splitlines(), 1):
                code = line.split("#")[0]
                if ("np.load(" in code and "allow_pickle=False" not in code) or \
                        "pickle.load" in code or "import pickle" in code:
                    offenders.append(f"{path.relative_to(root)}:{lineno}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_planning_imports_no_heavy_modules():
    """Stage modules keep pxr/warp imports inside run(), so planning a build stays fast."""
    code = ("import sys; from pipeline.registry import load_stages; load_stages(); "
            "print(sorted(m for m in ('pxr', 'warp', 'cv2', 'trimesh', 'scipy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(HERE.parent.parent))
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("out", ["capture", "capture/sub", "."])
def test_an_output_folder_overlapping_an_input_is_refused(tmp_path, out):
    (tmp_path / "capture").mkdir()
    (tmp_path / "avatarbake.toml").write_text(f'[project]\nname = "x"\nout = "{out}"\n[capture]\npath = "capture"\n')
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(tmp_path), "build", "--dry-run"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    assert ("overlaps the output folder" in proc.stderr) or ("must not be the project folder" in proc.stderr)


def _dry_run(folder):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "-p", str(folder), "build", "--dry-run"],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("project, expected", [
    ('out = "../elsewhere"', "lies outside the project's folder"),
    ('out = "/etc/avatar"\nout_outside_project = true', "system or home folder"),
    ('out = "/usr/lib"\nout_outside_project = true', "system or home folder"),
    ('out = "a_file"', "is a file; it must name a folder"),
    ('out_outside_project = "yes"', "must be true or false"),
])
def test_output_folders_that_would_write_where_they_should_not_are_refused(tmp_path, project, expected):
    folder = tmp_path / "proj"
    folder.mkdir()
    (folder / "a_file").write_text("not a folder\n")
    (folder / "avatarbake.toml").write_text(f'[project]\nname = "x"\n{project}\n')
    proc = _dry_run(folder)
    assert proc.returncode == 2 and expected in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert str(folder / "avatarbake.toml") in proc.stderr or "avatarbake.toml" in proc.stderr


def test_an_output_folder_outside_the_project_is_allowed_on_purpose(tmp_path):
    folder = tmp_path / "proj"
    folder.mkdir()
    (folder / "capture").mkdir()
    (folder / "avatarbake.toml").write_text('[project]\nname = "x"\nout = "../renders"\nout_outside_project = true\n')
    proc = _dry_run(folder)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("table", ['[simulate]\ndx = inf', '[simulate]\ndx = nan', '[simulate]\nmax_frames = -3',
                                   '[eval_physics]\noracle_decades = [0.5, inf]'])
def test_non_finite_and_negative_settings_are_refused_before_anything_runs(tmp_path, table):
    (tmp_path / "capture").mkdir()
    (tmp_path / "avatarbake.toml").write_text(f'[project]\nname = "x"\n[capture]\npath = "capture"\n{table}\n')
    proc = _dry_run(tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "avatarbake.toml:" in proc.stderr and ("finite" in proc.stderr or ">= 0" in proc.stderr)


def test_a_project_file_that_is_not_utf8_is_named(tmp_path):
    (tmp_path / "avatarbake.toml").write_bytes(b'[project]\nname = "\xff\xfe"\n')
    proc = _dry_run(tmp_path)
    assert proc.returncode == 2 and "not UTF-8" in proc.stderr and "Traceback" not in proc.stderr
