"""Expanding a project into tasks, computing stage keys, and saying why a task must run.

A task is one stage, or one stage for one motion (``simulate[walk]``). Its key is the hash of
(stage name, stage version, canonical parameters, motion entry, content digest of every
input). Upstream inputs contribute the digest of the upstream's *published output*, not its
key, so an upstream that reruns and produces the same bytes does not cascade downstream.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.config import ConfigError, Project, check_tree_inside, resolve_inside
from pipeline.digest import StatCache, canonical_json, combine
from pipeline.stage import ProjectPath, StageOutput, params_to_dict
from pipeline.store import Store, check_outputs, publish_dir, read_manifest


@dataclass
class Task:
    name: str
    stage: str
    motion: dict | None
    params: Any
    upstream: dict[str, str] = field(default_factory=dict)     # input name -> task name
    files: dict[str, Path] = field(default_factory=dict)       # input name -> project path
    file_roots: dict[str, Path] = field(default_factory=dict)  # input name -> folder it may not leave
    publish: Path = Path()

    @property
    def params_dict(self) -> dict:
        return params_to_dict(self.params)


@dataclass
class Decision:
    action: str            # "skip" | "restore" | "run" | "pending"
    reason: str
    key: str | None = None
    input_digests: dict[str, str] = field(default_factory=dict)


def task_name(stage: str, motion: dict | None) -> str:
    return stage if motion is None else f"{stage}[{motion['name']}]"


def expand(project: Project) -> dict[str, Task]:
    """All tasks of the project, in a dependency (topological) order."""
    tasks: dict[str, Task] = {}
    for stage_name, cls in project.stages.items():
        params = project.params[stage_name]
        motions = project.motions if cls.fan_out == "motion" else [None]
        for motion in motions:
            task = Task(name=task_name(stage_name, motion), stage=stage_name, motion=motion,
                        params=params,
                        publish=publish_dir(project.out, stage_name,
                                            None if motion is None else motion["name"]))
            declared = cls.needs(params, project, motion) if cls.fan_out else cls.needs(params, project)
            for input_name, need in declared.items():
                if isinstance(need, ProjectPath):
                    where = f"{project.file}: [{cls.table()}] input {input_name!r}"
                    root = project.own_dir if need.own else project.dir
                    path = resolve_inside(root, need.path, where)
                    if need.optional and not path.exists():
                        continue
                    _refuse_overlap(project, path, where)
                    task.files[input_name] = path
                    task.file_roots[input_name] = root
                    continue
                if not isinstance(need, StageOutput):
                    raise TypeError(f"stage {stage_name}: input {input_name!r} is neither "
                                    f"StageOutput nor ProjectPath")
                up_cls = project.stages.get(need.stage)
                if up_cls is None:
                    if need.optional:
                        continue
                    raise ConfigError(f"{project.file}: stage {stage_name!r} needs stage "
                                      f"{need.stage!r}, which is not part of this project")
                if up_cls.fan_out == "motion":
                    if need.same_motion and motion is not None:
                        task.upstream[input_name] = task_name(need.stage, motion)
                    else:
                        for m in project.motions:
                            task.upstream[f"{input_name}[{m['name']}]"] = task_name(need.stage, m)
                else:
                    task.upstream[input_name] = need.stage
            tasks[task.name] = task
    return _topological(tasks)


def _topological(tasks: dict[str, Task]) -> dict[str, Task]:
    ordered: dict[str, Task] = {}
    visiting: set[str] = set()

    def visit(name: str, chain: tuple[str, ...]) -> None:
        if name in ordered:
            return
        if name in visiting:
            raise ConfigError(f"stage dependency cycle: {' -> '.join(chain + (name,))}")
        visiting.add(name)
        for up in tasks[name].upstream.values():
            visit(up, chain + (name,))
        visiting.discard(name)
        ordered[name] = tasks[name]

    for name in tasks:
        visit(name, ())
    return ordered


def select(tasks: dict[str, Task], targets: list[str]) -> dict[str, Task]:
    """The targets (stage names or task names) and everything they need."""
    if not targets:
        return tasks
    wanted: set[str] = set()
    for target in targets:
        matches = [n for n, t in tasks.items() if n == target or t.stage == target]
        if not matches:
            raise ConfigError(f"unknown target {target!r} (stages: "
                              f"{', '.join(sorted({t.stage for t in tasks.values()}))})")
        stack = list(matches)
        while stack:
            name = stack.pop()
            if name not in wanted:
                wanted.add(name)
                stack.extend(tasks[name].upstream.values())
    return {n: t for n, t in tasks.items() if n in wanted}


def _refuse_overlap(project: Project, path: Path, where: str) -> None:
    """A build publishes into `out`: an input that is `out`, lies inside it or contains it would
    be overwritten or deleted by a build (an `out` naming the capture folder, say)."""
    out, resolved = project.out.resolve(), path.resolve()
    if out == resolved or resolved in out.parents or out in resolved.parents:
        raise ConfigError(f"{where}: {resolved} overlaps the output folder {out} ([project] out): builds "
                          f"would write over it. Choose an 'out' apart from every input")


def file_input_digest(path: Path, root: Path, stat_cache: StatCache) -> str:
    if not path.exists():
        raise ConfigError(f"input {path} does not exist")
    check_tree_inside(path, root, f"input {path}")
    return combine(stat_cache.tree(path))


def compute_key(task: Task, version: int, input_digests: dict[str, str]) -> str:
    material = {
        "stage": task.stage,
        "version": version,
        "params": task.params_dict,
        "motion": task.motion,
        "inputs": input_digests,
    }
    return hashlib.sha256(canonical_json(material).encode()).hexdigest()


def _why_changed(old: dict, task: Task, version: int, input_digests: dict[str, str]) -> str:
    if old.get("version") != version:
        return f"stage version changed ({old.get('version')} -> {version})"
    old_params, new_params = old.get("params", {}), task.params_dict
    for name in sorted(set(old_params) | set(new_params)):
        if old_params.get(name) != new_params.get(name):
            return f"parameter {name} changed ({old_params.get(name)!r} -> {new_params.get(name)!r})"
    if old.get("motion") != task.motion:
        return "motion entry changed"
    old_inputs = old.get("input_digests", {})
    for name in sorted(set(old_inputs) | set(input_digests)):
        if old_inputs.get(name) != input_digests.get(name):
            return f"input {name} changed"
    return "key changed"


def decide(task: Task, version: int, input_digests: dict[str, str], store: Store,
           forced: bool) -> Decision:
    key = compute_key(task, version, input_digests)
    manifest = read_manifest(task.publish)
    if forced:
        return Decision("run", "forced", key, input_digests)
    if manifest is None:
        reason = "output missing" if task.publish.exists() or store.entry(task.name, key).exists() else "new"
    elif manifest.get("key") != key:
        reason = _why_changed(manifest, task, version, input_digests)
    else:
        problem = check_outputs(task.publish, manifest, store.stat_cache)
        if problem is None:
            return Decision("skip", "up to date", key, input_digests)
        reason = problem
    if store.cached(task.name, key) is not None:
        return Decision("restore", f"{reason}; restored from cache", key, input_digests)
    return Decision("run", reason, key, input_digests)


