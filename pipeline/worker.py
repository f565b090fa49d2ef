"""Running one task: in a child process (local executor) or a Dask worker.

The task spec is plain data (strings, numbers, dicts) so it can cross a process or network
boundary. The stage's stdout/stderr go to its log file; the parent hears progress and the
result through ``send``.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback
from pathlib import Path
from typing import Callable

from pipeline.registry import load_stages
from pipeline.stage import Context, StageError, is_input_error, make_params


def failure_event(task: str, exc: BaseException) -> tuple:
    """The executors' ("failed", task, message, kind) event for an exception a stage raised."""
    bad_input = is_input_error(exc)
    message = str(exc) if isinstance(exc, StageError) or bad_input else f"{type(exc).__name__}: {exc}"
    return ("failed", task, message, "input" if bad_input else "stage")


def run_task(spec: dict, send: Callable[[tuple], None]) -> dict:
    """Run the stage in ``spec`` into ``spec['tmp']``. Returns the info dict; raises on failure."""
    stages = load_stages()
    cls = stages[spec["stage"]]
    params = make_params(cls.Params, spec["params"], lambda key: f"{spec['task']} params")
    last_sent = [0.0]

    def progress(done: int, total: int, label: str) -> None:
        now = time.monotonic()
        if done >= total or now - last_sent[0] > 0.2:
            last_sent[0] = now
            send(("progress", spec["task"], int(done), int(total), str(label)))

    ctx = Context(task=spec["task"], stage=spec["stage"], motion=spec["motion"], params=params,
                  inputs={k: Path(v) for k, v in spec["inputs"].items()}, out=Path(spec["tmp"]),
                  publish_dir=Path(spec["publish"]), project_dir=Path(spec["project_dir"]),
                  provenance=spec["provenance"], progress_cb=progress)
    started = time.perf_counter()
    cls().run(ctx)
    missing = [name for name in cls.outputs if not (ctx.out / name).exists()]
    if missing:
        raise StageError(f"stage finished without writing its declared output(s): {', '.join(missing)}")
    return dict(ctx.info, wall_s=time.perf_counter() - started)


def child_main(spec: dict, conn) -> None:
    """Entry point of a local worker process."""
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    log_path = Path(spec["log"])
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w", buffering=1) as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        sys.stdout = os.fdopen(1, "w", buffering=1, closefd=False)
        sys.stderr = os.fdopen(2, "w", buffering=1, closefd=False)
        try:
            info = run_task(spec, conn.send)
        except BaseException as exc:  # report everything, including KeyboardInterrupt
            traceback.print_exc()
            with contextlib.suppress(Exception):
                conn.send(failure_event(spec["task"], exc))
            sys.stdout.flush()
            os._exit(1)
        conn.send(("done", spec["task"], info))
        sys.stdout.flush()
        sys.stderr.flush()
