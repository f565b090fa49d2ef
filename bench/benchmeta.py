"""What every benchmark JSON records: machine, device, git revision, versions."""
from __future__ import annotations

import json
import os
import platform
import socket
import subprocess
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def git_rev() -> str:
    """Short HEAD revision, with "+dirty" when tracked files differ from it (a run of uncommitted code).
    AVATARBAKE_GIT_REV overrides it where the tree was copied without its .git (the GPU machine)."""
    if os.environ.get("AVATARBAKE_GIT_REV"):
        return os.environ["AVATARBAKE_GIT_REV"]
    here = Path(__file__).parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True,
                             cwd=here, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=here, check=True).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine(device: str = "cpu") -> dict:
    info = {
        "host": socket.gethostname(),
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "device": device,
        "card": None,
        "git_rev": git_rev(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    try:
        import warp as wp

        info["warp_version"] = wp.config.version
        if device.startswith("cuda"):
            wp.init()
            info["card"] = wp.get_device(device).name
    except Exception:  # benchmarks that need no Warp still record the machine
        pass
    return info


def write(name: str, record: dict) -> Path:
    """bench/results/<name>.json, or under $BENCH_RESULTS (a GPU machine's output folder)."""
    folder = Path(os.environ["BENCH_RESULTS"]) if os.environ.get("BENCH_RESULTS") else RESULTS
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path
