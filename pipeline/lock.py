"""One build at a time per output folder (an advisory ``flock`` on ``.avatarbake/lock``).

The lock dies with its process, so a build killed with SIGKILL never leaves a stale lock.
"""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path


class LockHeld(Exception):
    pass


class BuildLock:
    def __init__(self, state_dir: Path):
        self.path = state_dir / "lock"
        self.fh = None

    def holder(self) -> str:
        try:
            return self.path.read_text().strip() or "unknown"
        except OSError:
            return "unknown"

    def acquire(self, wait_s: float = 0.0, on_wait=None) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fh = open(self.path, "a+")
        deadline = time.monotonic() + wait_s
        told = False
        while True:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    fh.close()
                    raise LockHeld(f"another avatarbake build is running on {self.path.parent.parent} "
                                   f"({self.holder()}); wait for it, or pass --wait SECONDS") from None
                if on_wait and not told:
                    on_wait(self.holder())
                    told = True
                time.sleep(0.2)
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} on {os.uname().nodename}\n")
        fh.flush()
        self.fh = fh

    def release(self) -> None:
        if self.fh is not None:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
            self.fh.close()
            self.fh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()
