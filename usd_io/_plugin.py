"""Registers avatarbake's codeless schema plugin (GarmentPhysicsAPI) with USD.

USD builds its schema registry once, the first time anything asks for it; a plugin
registered after that is not seen by that process. `usd_io/__init__.py` therefore calls
`register_schema_plugin()` before importing any module that touches the registry.
"""
from __future__ import annotations

import warnings

from pxr import Plug, Usd

from schemas import SCHEMAS_DIR

GARMENT_PHYSICS_API = "GarmentPhysicsAPI"


class SchemaPluginError(RuntimeError):
    """The GarmentPhysicsAPI schema could not be made visible to USD."""


def _schema_is_visible() -> bool:
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(GARMENT_PHYSICS_API) is not None


def _late_registration_message() -> str:
    return (
        f"{GARMENT_PHYSICS_API} is not in USD's schema registry although "
        f"{SCHEMAS_DIR / 'plugInfo.json'} was registered. The registry was built before "
        "usd_io was imported: import usd_io before anything uses pxr.Usd, or set "
        f"PXR_PLUGINPATH_NAME={SCHEMAS_DIR}."
    )


def register_schema_plugin() -> bool:
    """Register schemas/plugInfo.json (idempotent). Returns whether the schema is visible.

    Does not raise, so that importing usd_io never fails; writers and readers that need
    the schema call `require_garment_physics_schema()`, which does.
    """
    # RegisterPlugins returns only newly registered plugins, so calling it again is harmless
    # (e.g. when PXR_PLUGINPATH_NAME already points at schemas/).
    Plug.Registry().RegisterPlugins(str(SCHEMAS_DIR))
    visible = _schema_is_visible()
    if not visible:
        warnings.warn(_late_registration_message(), RuntimeWarning, stacklevel=2)
    return visible


def require_garment_physics_schema() -> None:
    """Raise SchemaPluginError unless GarmentPhysicsAPI is known to this process."""
    if not _schema_is_visible():
        raise SchemaPluginError(_late_registration_message())
