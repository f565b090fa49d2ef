import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from abproject import ABProject  # noqa: E402


@pytest.fixture
def abproject(tmp_path):
    return ABProject(tmp_path / "proj")


@pytest.fixture
def abstages(monkeypatch):
    """The test stages loaded in this process (for planner unit tests)."""
    monkeypatch.setenv("AVATARBAKE_STAGES", "abtest_stages")
    monkeypatch.syspath_prepend(str(HERE))
    from pipeline.registry import load_stages

    return load_stages()
