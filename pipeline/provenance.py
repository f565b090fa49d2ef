"""Where an output came from: tool version and the git revision of the tool's source."""
from __future__ import annotations

import functools
import subprocess
from pathlib import Path

from pipeline import __version__


@functools.lru_cache(maxsize=1)
def git_revision() -> str:
    """The source checkout's revision (with ``-dirty`` for local edits), or ``unknown``."""
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def tool_info() -> dict:
    return {"tool": "avatarbake", "tool_version": __version__, "git_rev": git_revision()}
