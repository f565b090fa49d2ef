"""Fixtures for the usd_io tests (defined in usd_test_data.py, a uniquely named module so
tests can import its helpers without clashing with other folders' conftest modules)."""
from usd_test_data import built_asset, cylinder_rig, grid_garment  # noqa: F401
