"""The build loop: decide each task when its inputs are known, run what must run, publish.

Decisions are made as late as possible: a task's key needs the digests of its upstream
outputs, which exist only once the upstream is up to date, restored or rebuilt.
"""
from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from pipeline import __version__, provenance
from pipeline.config import Project
from pipeline.digest import StatCache
from pipeline.lock import BuildLock
from pipeline.plan import Decision, Task, decide, expand, file_input_digest, select
from pipeline.store import PROVENANCE, Store, changed_outputs, make_tmp_dir, read_manifest, task_slug


class EditedOutputs(Exception):
    """Published outputs changed after the build wrote them: a build would replace them."""

    def __init__(self, project: Project, edited: dict[str, list[Path]]):
        self.edited = edited
        files = [f for paths in edited.values() for f in paths]
        shown = "\n".join(f"  {f}" for f in files[:10]) + (f"\n  ... and {len(files) - 10} more" if len(files) > 10 else "")
        overrides = project.own_dir / "overrides" / "asset.usda"
        super().__init__(
            f"{len(files)} published output file(s) changed since the build wrote them:\n{shown}\n"
            f"A build replaces its outputs, so it stops here rather than drop these changes.\n"
            f"  To keep a USD edit: author it in {overrides}, a layer that asset.usda (and so every "
            f"shot) sublayers strongest and that builds never write; then discard the edited copies.\n"
            f"  To discard them: avatarbake build --discard-edits (the edited files are moved to "
            f"{project.state_dir / 'discarded'} first, nothing is deleted).")


@dataclass
class TaskOutcome:
    task: str
    action: str            # skip | restore | run | pending | failed | skipped-upstream
    reason: str
    status: str = "ok"     # ok | failed | skipped | planned
    wall_s: float = 0.0
    info: dict = field(default_factory=dict)
    error: str | None = None
    log: str | None = None
    bad_input: bool = False  # failed on its input or settings (exit 2), not a crash


@dataclass
class BuildResult:
    outcomes: dict[str, TaskOutcome]
    wall_s: float
    log_file: Path | None = None

    @property
    def failed(self) -> list[TaskOutcome]:
        return [o for o in self.outcomes.values() if o.status == "failed"]

    @property
    def ran(self) -> list[TaskOutcome]:
        return [o for o in self.outcomes.values() if o.action == "run" and o.status == "ok"]

    @property
    def up_to_date(self) -> bool:
        return all(o.action == "skip" for o in self.outcomes.values())


class Reporter:
    """Receives engine events; the CLI supplies one that prints."""

    def plan(self, task: str, decision: Decision) -> None: ...
    def started(self, task: str, reason: str) -> None: ...
    def progress(self, task: str, done: int, total: int, label: str) -> None: ...
    def finished(self, outcome: TaskOutcome) -> None: ...
    def waiting_for_lock(self, holder: str) -> None: ...
    def tick(self, running: list[str]) -> None:
        """Called about twice a second while tasks run (a reporter may print a heartbeat)."""


class Engine:
    def __init__(self, project: Project, executor=None, reporter: Reporter | None = None):
        self.project = project
        self.out = project.out
        self.state = project.state_dir
        self.stat_cache = StatCache(self.state / "statcache.json")
        self.store = Store(self.out, self.stat_cache)
        self.executor = executor
        self.reporter = reporter or Reporter()
        self.tasks = expand(project)

    # ---- planning ----------------------------------------------------------------------

    def _inputs_of(self, task: Task, published: dict[str, dict]) -> dict[str, str] | None:
        digests = {}
        for name, path in task.files.items():
            digests[name] = file_input_digest(path, task.file_roots.get(name, self.project.dir), self.stat_cache)
        for name, upstream in task.upstream.items():
            manifest = published.get(upstream)
            if manifest is None:
                return None
            digests[name] = manifest["output_digest"]
        return digests

    def _decide(self, task: Task, published: dict[str, dict], forced: set[str]) -> Decision:
        digests = self._inputs_of(task, published)
        if digests is None:
            pending = [u for u in task.upstream.values() if u not in published]
            return Decision("pending", f"input from {pending[0]} will be rebuilt")
        cls = self.project.stages[task.stage]
        return decide(task, cls.version, digests, self.store,
                      forced=task.name in forced or task.stage in forced)

    def edited_outputs(self, targets: list[str] = ()) -> dict[str, list[Path]]:
        """Task -> files in its publish folder that differ from what its build recorded: changed
        content (size, mtime or inode changed and the digest with them) or files added since."""
        edited = {}
        for name, task in select(self.tasks, list(targets)).items():
            manifest = read_manifest(task.publish)
            if manifest is None:
                continue
            _missing, changed = changed_outputs(task.publish, manifest, self.stat_cache)
            recorded = set(manifest.get("outputs", {})) | {PROVENANCE}
            # an operating system's or editor's droppings (.DS_Store, file~) are not edits
            added = sorted(p.relative_to(task.publish).as_posix() for p in task.publish.rglob("*")
                           if (p.is_file() or p.is_symlink()) and p.relative_to(task.publish).as_posix() not in recorded
                           and not p.name.startswith(".") and not p.name.endswith("~"))
            files = [task.publish / rel for rel in changed + added]
            if files:
                edited[name] = files
        return edited

    def _set_edits_aside(self, edited: dict[str, list[Path]]) -> Path:
        """Move edited published files under .avatarbake/discarded/<time>/<task>/: the build then
        sees them missing and restores or rebuilds them."""
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
        aside = self.state / "discarded" / stamp
        for name, files in edited.items():
            task = self.tasks[name]
            for path in files:
                target = aside / task_slug(name) / path.relative_to(task.publish)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(path, target)
            self.stat_cache.forget(task.publish)
        return aside

    def dry_run(self, targets: list[str] = (), force: list[str] = (),
                discard_edits: bool = False) -> dict[str, Decision]:
        """What a build would do, without running or writing anything but the stat cache."""
        tasks = select(self.tasks, list(targets))
        edited = {} if discard_edits else self.edited_outputs(targets)
        published: dict[str, dict] = {}
        decisions: dict[str, Decision] = {}
        for name, task in tasks.items():
            if name in edited:
                decisions[name] = Decision("edited", f"{edited[name][0].relative_to(self.out)} changed since "
                                           f"the build wrote it; a build stops here (--discard-edits replaces it)")
                published[name] = read_manifest(task.publish)
                continue
            decision = self._decide(task, published, set(force))
            decisions[name] = decision
            if decision.action == "skip":
                published[name] = read_manifest(task.publish)
            elif decision.action == "restore":
                published[name] = read_manifest(self.store.entry(name, decision.key))
        self.stat_cache.save()
        return decisions

    def verify(self) -> tuple[list[str], dict]:
        """Hash every published output and every cache entry by content (the stat cache is not
        trusted: a flipped byte keeps size and mtime) against its recorded digests. Returns
        (problems, counts); a problem names the file."""
        problems: list[str] = []
        counts = {"outputs": 0, "cache_entries": 0, "files": 0, "bytes": 0}

        def check(folder: Path, what: str) -> None:
            manifest = read_manifest(folder)
            if manifest is None:
                problems.append(f"{folder / PROVENANCE}: {what}: provenance unreadable")
                return
            missing, changed = changed_outputs(folder, manifest, None)
            problems.extend(f"{folder / rel}: {what}: missing" for rel in missing)
            problems.extend(f"{folder / rel}: {what}: content differs from its recorded digest" for rel in changed)
            for rel in manifest.get("outputs", {}):
                if (folder / rel).is_file():
                    counts["files"] += 1
                    counts["bytes"] += (folder / rel).stat().st_size

        for task in self.tasks.values():
            if task.publish.is_dir():
                counts["outputs"] += 1
                check(task.publish, f"published output of {task.name}")
        if self.store.root.is_dir():
            for task_dir in sorted(self.store.root.iterdir()):
                for entry in sorted(task_dir.iterdir()):
                    if entry.name.startswith("."):
                        continue
                    counts["cache_entries"] += 1
                    check(entry, f"cache entry of {task_dir.name}")
        return problems, counts

    # ---- building ----------------------------------------------------------------------

    def build(self, targets: list[str] = (), force: list[str] = (), lock_wait_s: float = 0.0,
              keep_going: bool = False, discard_edits: bool = False) -> BuildResult:
        """Bring the targets up to date. Raises EditedOutputs, before running anything, when a
        published output was changed by hand, unless ``discard_edits`` sets those files aside."""
        started = time.perf_counter()
        lock = BuildLock(self.state)
        lock.acquire(lock_wait_s, on_wait=self.reporter.waiting_for_lock)
        try:
            edited = self.edited_outputs(targets)
            if edited and not discard_edits:
                raise EditedOutputs(self.project, edited)
            if edited:
                self._set_edits_aside(edited)
            self.store.clean_stale()
            result = self._build(select(self.tasks, list(targets)), set(force), keep_going)
        finally:
            self.stat_cache.save()
            lock.release()
        result.wall_s = time.perf_counter() - started
        result.log_file = self._write_log(result)
        return result

    def _build(self, tasks: dict[str, Task], forced: set[str], keep_going: bool) -> BuildResult:
        published: dict[str, dict] = {}
        outcomes: dict[str, TaskOutcome] = {}
        waiting = dict(tasks)
        running: dict[str, tuple[Task, Decision, Path, float]] = {}
        stop = False
        try:
            while waiting or running:
                progressed = False
                for name in list(waiting):
                    task = waiting[name]
                    bad = [u for u in task.upstream.values()
                           if u in outcomes and outcomes[u].status in ("failed", "skipped")]
                    if bad or (stop and name not in running):
                        why = f"upstream {bad[0]} failed" if bad else "build stopped after a failure"
                        outcomes[name] = TaskOutcome(name, "skipped", why, status="skipped")
                        self.reporter.finished(outcomes[name])
                        del waiting[name]
                        progressed = True
                        continue
                    if any(u not in published for u in task.upstream.values()):
                        continue
                    decision = self._decide(task, published, forced)
                    if decision.action == "skip":
                        published[name] = read_manifest(task.publish)
                        outcomes[name] = TaskOutcome(name, "skip", decision.reason)
                        self.reporter.finished(outcomes[name])
                    elif decision.action == "restore":
                        published[name] = self.store.restore(name, decision.key, task.publish)
                        outcomes[name] = TaskOutcome(name, "restore", decision.reason)
                        self.reporter.finished(outcomes[name])
                    else:
                        if self.executor.free_slots <= 0:
                            continue
                        running[name] = self._submit(task, decision, published)
                        self.reporter.started(name, decision.reason)
                    del waiting[name]
                    progressed = True
                if not running:
                    if waiting and not progressed:
                        raise RuntimeError(f"scheduler stalled on {sorted(waiting)}")
                    continue
                self.reporter.tick(list(running))
                for event in self.executor.poll(timeout=0.5):
                    kind, name = event[0], event[1]
                    if kind == "progress":
                        self.reporter.progress(name, *event[2:])
                        continue
                    task, decision, tmp, t0 = running.pop(name)
                    wall = time.perf_counter() - t0
                    log = str(self._log_path(name))
                    if kind == "done":
                        attempt = event[2].pop("_attempt_dir", None)
                        if attempt is not None:       # a Dask attempt wrote beside tmp
                            _remove_attempts(tmp, keep=Path(attempt))
                            _remove_tree(tmp)
                            tmp = Path(attempt)
                        try:
                            published[name] = self._publish(task, decision, tmp, event[2], wall)
                            outcomes[name] = TaskOutcome(name, "run", decision.reason, wall_s=wall,
                                                         info=event[2], log=log)
                        except Exception as exc:  # publishing problems are that stage's failure
                            outcomes[name] = TaskOutcome(name, "run", decision.reason, "failed",
                                                         wall, error=f"publishing failed: {exc}", log=log)
                    else:
                        outcomes[name] = TaskOutcome(name, "run", decision.reason, "failed", wall,
                                                     error=event[2], log=log,
                                                     bad_input=len(event) > 3 and event[3] == "input")
                    if outcomes[name].status == "failed":
                        _remove_attempts(tmp)
                        _remove_tree(tmp)
                        stop = stop or not keep_going
                    self.reporter.finished(outcomes[name])
        except BaseException:
            self.executor.cancel_all()
            for _task, _decision, tmp, _t0 in running.values():
                _remove_tree(tmp)
            raise
        return BuildResult({n: outcomes[n] for n in tasks if n in outcomes}, 0.0)

    def _log_path(self, task: str) -> Path:
        return self.state / "logs" / f"{task_slug(task)}.log"

    def _submit(self, task: Task, decision: Decision, published: dict[str, dict]):
        tmp = make_tmp_dir(task.publish)
        inputs = {name: str(path) for name, path in task.files.items()}
        for name, upstream in task.upstream.items():
            inputs[name] = str(self.tasks[upstream].publish)
        spec = {
            "task": task.name,
            "stage": task.stage,
            "motion": task.motion,
            "params": task.params_dict,
            "inputs": inputs,
            "tmp": str(tmp),
            "publish": str(task.publish),
            "project_dir": str(self.project.dir),
            "log": str(self._log_path(task.name)),
            "provenance": self._provenance(task, decision),
        }
        self.executor.submit(spec)
        return task, decision, tmp, time.perf_counter()

    def _provenance(self, task: Task, decision: Decision) -> dict:
        return {
            "tool": "avatarbake",
            "tool_version": __version__,
            "git_rev": provenance.git_revision(),
            "task": task.name,
            "stage": task.stage,
            "version": self.project.stages[task.stage].version,
            "key": decision.key,
            "params": task.params_dict,
            "motion": task.motion,
            "input_digests": decision.input_digests,
        }

    def _publish(self, task: Task, decision: Decision, tmp: Path, info: dict, wall: float) -> dict:
        manifest = dict(self._provenance(task, decision),
                        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                        host=socket.gethostname(), wall_s=round(wall, 3), info=info)
        return self.store.publish(tmp, task.publish, manifest)

    def _write_log(self, result: BuildResult) -> Path:
        logs = self.state / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        record = {
            "project": str(self.project.file),
            "finished": stamp,
            "wall_s": round(result.wall_s, 3),
            "executor": getattr(self.executor, "name", None),
            "tasks": {name: {"action": o.action, "reason": o.reason, "status": o.status,
                             "wall_s": round(o.wall_s, 3), "info": o.info, "error": o.error}
                      for name, o in result.outcomes.items()},
        }
        path = logs / f"build-{stamp}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True))
        os.replace(tmp, path)
        last = logs / "last-build.json"
        tmp = last.with_suffix(".tmp")
        tmp.write_text(json.dumps(record, indent=2, sort_keys=True))
        os.replace(tmp, last)
        return path


def _remove_attempts(tmp: Path, keep: Path | None = None) -> None:
    """Remove attempt folders of a task (a retried Dask task leaves its dead attempts)."""
    for attempt in tmp.parent.glob(f"{tmp.name}-a*"):
        if keep is None or attempt != keep:
            _remove_tree(attempt)


def _remove_tree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)
