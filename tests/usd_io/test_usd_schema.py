"""The codeless GarmentPhysicsAPI schema plugin: registered by `import usd_io`, loadable
from PXR_PLUGINPATH_NAME alone, restricted to Mesh, documented fallbacks."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Sdf, Usd, UsdGeom

import usd_io
from schemas import SCHEMAS_DIR

REPO = Path(__file__).resolve().parents[2]
EXPECTED_FALLBACKS = {
    "youngsModulus": 1.0e6, "poissonsRatio": 0.3, "density": 300.0, "shearStiffness": 500.0,
    "normalStiffness": 500.0, "frictionAngle": 40.0, "restShapeAlpha": 1.0, "thickness": 0.001,
}


def run_fresh_python(code: str, env_extra: dict | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    env.update(env_extra or {})
    env["PYTHONPATH"] = str(REPO)
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


PROBE = """
import json
from pxr import Usd, UsdGeom
definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("GarmentPhysicsAPI")
stage = Usd.Stage.CreateInMemory()
mesh = UsdGeom.Mesh.Define(stage, "/m").GetPrim()
xform = UsdGeom.Xform.Define(stage, "/x").GetPrim()
print(json.dumps({
    "found": definition is not None,
    "properties": list(definition.GetPropertyNames()) if definition else [],
    "mesh": bool(definition and mesh.CanApplyAPI("GarmentPhysicsAPI")),
    "xform": bool(definition and xform.CanApplyAPI("GarmentPhysicsAPI")),
}))
"""


def test_import_usd_io_registers_schema_in_a_fresh_process():
    seen = run_fresh_python("import usd_io\n" + PROBE)
    assert seen["found"]
    assert sorted(seen["properties"]) == sorted(f"garmentPhysics:{p}" for p in EXPECTED_FALLBACKS)
    assert seen["mesh"] and not seen["xform"]


def test_plugin_path_alone_loads_schema_for_a_dcc():
    """What a DCC user does: no usd_io, just PXR_PLUGINPATH_NAME=schemas/."""
    seen = run_fresh_python(PROBE, {"PXR_PLUGINPATH_NAME": str(SCHEMAS_DIR)})
    assert seen["found"] and seen["mesh"] and not seen["xform"]


def test_without_registration_the_schema_is_unknown():
    """Control for the two tests above: the probe really depends on the plugin."""
    assert not run_fresh_python(PROBE)["found"]


def test_registry_built_before_import_gives_a_clear_error():
    seen = run_fresh_python(
        "import json, warnings\n"
        "from pxr import Usd\nUsd.SchemaRegistry()\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import usd_io\n"
        "try:\n    usd_io.require_garment_physics_schema(); raised = ''\n"
        "except usd_io.SchemaPluginError as error:\n    raised = str(error)\n"
        "print(json.dumps({'warned': any('PXR_PLUGINPATH_NAME' in str(w.message) for w in caught), 'raised': raised}))"
    )
    # USD 26.11 does not pick up a plugin registered after its schema registry exists, so
    # usd_io warns at import and writers raise, both naming the fix.
    assert seen["warned"]
    assert "PXR_PLUGINPATH_NAME" in seen["raised"]


def test_fallbacks_match_documentation():
    assert usd_io.physics_fallbacks() == pytest.approx(EXPECTED_FALLBACKS, rel=1e-6)
    assert set(usd_io.PHYSICS_PARAMETERS) == set(EXPECTED_FALLBACKS)


def test_documented_source_and_generated_schema_agree():
    """schema.usda (documented source) and generatedSchema.usda define the same properties,
    types and fallbacks, and every property is documented with its unit or 'dimensionless'."""
    source_layer = Sdf.Layer.FindOrOpen(str(SCHEMAS_DIR / "schema.usda"))
    generated_layer = Sdf.Layer.FindOrOpen(str(SCHEMAS_DIR / "generatedSchema.usda"))
    source = source_layer.GetPrimAtPath("/GarmentPhysicsAPI")
    generated = generated_layer.GetPrimAtPath("/GarmentPhysicsAPI")
    assert source.customData["apiSchemaCanOnlyApplyTo"] == ["Mesh"]
    assert source.customData["apiSchemaType"] == "singleApply"
    assert sorted(source.properties.keys()) == sorted(generated.properties.keys())
    for name in source.properties.keys():
        documented, loaded = source.properties[name], generated.properties[name]
        assert documented.typeName == loaded.typeName and documented.default == loaded.default, name
        assert "Fallback" in documented.documentation, name
    plugin_info = json.loads("\n".join(l for l in (SCHEMAS_DIR / "plugInfo.json").read_text().splitlines() if not l.lstrip().startswith("#")))
    info = plugin_info["Plugins"][0]["Info"]["Types"]["AvatarbakeGarmentPhysicsAPI"]
    assert info["apiSchemaCanOnlyApplyTo"] == ["Mesh"] and info["schemaKind"] == "singleApplyAPI"


def test_api_applies_to_mesh_only():
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Mesh").GetPrim()
    assert mesh.CanApplyAPI(usd_io.GARMENT_PHYSICS_API)
    for name, schema in (("Xform", UsdGeom.Xform), ("Points", UsdGeom.Points), ("Cube", UsdGeom.Cube)):
        assert not schema.Define(stage, f"/{name}").GetPrim().CanApplyAPI(usd_io.GARMENT_PHYSICS_API)
    mesh.ApplyAPI(usd_io.GARMENT_PHYSICS_API)
    assert mesh.GetAttribute("garmentPhysics:frictionAngle").Get() == pytest.approx(40.0)
