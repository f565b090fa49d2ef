"""Fixtures for the Blender (DCC) import test: the usd_io test fixtures (a 3-joint skinned
cylinder and a 6x6 garment grid, tests/usd_io/usd_test_data.py) are reused, not copied."""
from __future__ import annotations

import sys
from pathlib import Path

_USD_IO_TESTS = str(Path(__file__).resolve().parent.parent / "usd_io")
if _USD_IO_TESTS not in sys.path:  # when tests/dcc runs alone, tests/usd_io's conftest is not collected
    sys.path.insert(0, _USD_IO_TESTS)

from usd_test_data import built_asset, cylinder_rig, grid_garment  # noqa: E402,F401
