import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from fake_build import make_fake_build  # noqa: E402


@pytest.fixture(scope="session")
def fake_report(tmp_path_factory):
    """A report built from a complete fake build: (inputs, out folder, report dict)."""
    from stages.report_html import build_report

    root = tmp_path_factory.mktemp("fake")
    inputs = make_fake_build(root / "out")
    out = root / "out" / "report"
    report = build_report(inputs, out, title="fake report")
    return inputs, out, report
