"""Which stage modules make up the pipeline.

The built-in stages are listed in ``stages/__init__.py`` (``STAGE_MODULES``); adding a stage is
one module plus one line there. ``AVATARBAKE_STAGES`` (comma-separated module names) replaces
the list, which is how tests run the engine on a throwaway set of stages. Module names come
from the environment or our own package, never from a project file.
"""
from __future__ import annotations

import importlib
import os

from pipeline.stage import Stage, registry


def stage_modules() -> list[str]:
    override = os.environ.get("AVATARBAKE_STAGES")
    if override:
        return [m.strip() for m in override.split(",") if m.strip()]
    import stages

    return list(stages.STAGE_MODULES)


def load_stages() -> dict[str, type[Stage]]:
    """The registered stages of the active stage modules, in registration order."""
    modules = stage_modules()
    for name in modules:
        importlib.import_module(name)
    return {n: c for n, c in registry().items() if c.__module__ in modules}
