"""Executors run task specs and report events back to the engine.

Events are tuples: ``("progress", task, done, total, label)``, ``("done", task, info)``,
``("failed", task, message, kind)`` (kind "input": bad input or settings, "stage": anything
else; an executor that cannot tell sends no kind). The local executor runs each task in its own spawned process,
so a crash (or SIGKILL) of one stage is reported as that stage's failure.
"""
from __future__ import annotations

import multiprocessing as mp
import signal
from multiprocessing.connection import wait


class LocalExecutor:
    name = "local"

    def __init__(self, jobs: int = 1):
        self.jobs = max(1, int(jobs))
        self._ctx = mp.get_context("spawn")
        self._running: dict[str, tuple] = {}   # task -> (process, conn, finished_flag)

    @property
    def free_slots(self) -> int:
        return self.jobs - len(self._running)

    def submit(self, spec: dict) -> None:
        from pipeline.worker import child_main

        parent_conn, child_conn = self._ctx.Pipe(duplex=False)
        process = self._ctx.Process(target=child_main, args=(spec, child_conn),
                                    name=f"avatarbake:{spec['task']}", daemon=False)
        process.start()
        child_conn.close()
        self._running[spec["task"]] = (process, parent_conn, [False])

    def poll(self, timeout: float) -> list[tuple]:
        if not self._running:
            return []
        events = []
        waitables = {}
        for task, (process, conn, _) in self._running.items():
            waitables[conn] = task
            waitables[process.sentinel] = task
        for ready in wait(list(waitables), timeout):
            task = waitables[ready]
            if task not in self._running:
                continue
            process, conn, finished = self._running[task]
            if ready is conn:
                try:
                    while conn.poll():
                        event = conn.recv()
                        if event[0] in ("done", "failed"):
                            finished[0] = True
                            self._finish(task)
                        events.append(event)
                except (EOFError, OSError):
                    pass
            if task in self._running and not process.is_alive():
                # Drain anything the child sent just before it exited.
                try:
                    while conn.poll():
                        event = conn.recv()
                        events.append(event)
                        finished[0] = finished[0] or event[0] in ("done", "failed")
                except (EOFError, OSError):
                    pass
                self._finish(task)
                if not finished[0]:
                    code = process.exitcode
                    if code is not None and code < 0:
                        cause = f"worker process killed by signal {signal.Signals(-code).name}"
                    else:
                        cause = f"worker process exited with code {code} without a result"
                    events.append(("failed", task, cause))
        return events

    def _finish(self, task: str) -> None:
        process, conn, _ = self._running.pop(task)
        process.join(timeout=5)
        conn.close()

    def cancel_all(self) -> None:
        for task in list(self._running):
            process, _, _ = self._running[task]
            process.terminate()
        for task in list(self._running):
            process, _, _ = self._running[task]
            process.join(timeout=5)
            if process.is_alive():
                process.kill()
            self._finish(task)

    def shutdown(self) -> None:
        self.cancel_all()


def _resources_for(spec: dict) -> dict | None:
    """Dask resources a task needs: one GPU for stages configured to run on CUDA."""
    device = str(spec.get("params", {}).get("device", "cpu"))
    return {"GPU": 1} if device.startswith("cuda") else None


def run_on_dask_worker(spec: dict) -> dict:
    """Run a task on a Dask worker, in an attempt folder of its own.

    A task whose worker dies is retried by Dask on another worker; each attempt writes a fresh
    sibling of the engine's temporary folder (same depth, so relative paths still resolve),
    and the engine publishes only the attempt that returned.
    """
    import contextlib
    import secrets
    import shutil
    from pathlib import Path

    from pipeline.worker import run_task

    attempt = Path(f"{spec['tmp']}-a{secrets.token_hex(4)}")
    attempt.mkdir(parents=True)
    Path(spec["log"]).parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(spec["log"], "a", buffering=1) as log, contextlib.redirect_stdout(log), \
                contextlib.redirect_stderr(log):
            info = run_task(dict(spec, tmp=str(attempt)), send=lambda event: None)
    except BaseException:
        shutil.rmtree(attempt, ignore_errors=True)
        raise
    return dict(info, _attempt_dir=str(attempt))


class DaskExecutor:
    """Runs tasks on a Dask cluster; outputs and the cache live on storage all workers share."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, scheduler_file: str | None = None,
                 jobs: int = 1, connect_timeout_s: float = 5.0):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise RuntimeError("the dask executor needs the [farm] extra: "
                               "pip install 'avatarbake[farm]'") from None
        self.cluster = None
        if scheduler or scheduler_file:
            where = scheduler or f"scheduler file {scheduler_file}"
            try:
                self.client = Client(scheduler, scheduler_file=scheduler_file,
                                     timeout=f"{connect_timeout_s}s", set_as_default=False)
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConnectionError(f"cannot reach the Dask scheduler at {where}: {exc}") from None
        else:
            # No scheduler named: a cluster of `jobs` single-threaded workers on this machine.
            self.cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1,
                                        processes=True, dashboard_address=None)
            self.client = Client(self.cluster, set_as_default=False)
        self.jobs = max(1, jobs if self.cluster else sum(
            w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()) or 1)
        self._futures: dict = {}

    @property
    def free_slots(self) -> int:
        return self.jobs - len(self._futures)

    def submit(self, spec: dict) -> None:
        future = self.client.submit(run_on_dask_worker, spec, key=f"avatarbake-{spec['task']}-"
                                    f"{spec['provenance']['key'][:12]}-{id(spec):x}",
                                    resources=_resources_for(spec), pure=False)
        self._futures[future] = spec["task"]

    def poll(self, timeout: float) -> list[tuple]:
        import time

        if not self._futures:
            return []
        deadline = time.monotonic() + timeout
        while True:   # distributed.wait() needs a default client; ours is private
            done = [f for f in self._futures if f.done()]
            if done or time.monotonic() >= deadline:
                break
            time.sleep(0.02)
        events = []
        for future in done:
            task = self._futures.pop(future)
            try:
                events.append(("done", task, future.result()))
            except Exception as exc:  # the stage's own error, or KilledWorker after retries
                from pipeline.worker import failure_event

                events.append(failure_event(task, exc))
        return events

    def cancel_all(self) -> None:
        if self._futures:
            self.client.cancel(list(self._futures))
        self._futures.clear()

    def shutdown(self) -> None:
        self.cancel_all()
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()
