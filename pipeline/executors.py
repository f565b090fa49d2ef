"""Executors run task specs and report events back to the engine.

Events are tuples: ``("progress", task, done, total, label)``, ``("done", task, info)``,
``("failed", task, message)``. The local executor runs each task in its own spawned process,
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
