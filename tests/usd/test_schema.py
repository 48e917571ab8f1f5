"""The codeless schema: registration, fallbacks, and generated files in step with the source."""

from pathlib import Path

from pxr import Usd

import usdlightvol
from usdlightvol.usd import schema


def test_registered_with_fallbacks():
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/V", "Xform")
    assert prim.ApplyAPI("LightVolumeAPI")
    assert "LightVolumeAPI" in prim.GetAppliedSchemas()
    assert tuple(prim.GetAttribute("lightVolume:resolution").Get()) == (16, 16, 16)
    assert prim.GetAttribute("lightVolume:adaptiveResolution").Get() is True
    assert prim.GetAttribute("lightVolume:voxelsPerMeter").Get() == 3.0
    assert prim.GetAttribute("lightVolume:bake").Get() is True
    light = stage.DefinePrim("/L", "SphereLight")
    assert light.ApplyAPI("PointLightVolumeAPI")
    assert abs(light.GetAttribute("pointLightVolume:brightnessCutoff").Get() - 0.35) < 1e-7
    assert not light.GetAttribute("pointLightVolume:range").HasAuthoredValue()


def test_can_only_apply_to_xformable():
    stage = Usd.Stage.CreateInMemory()
    shader = stage.DefinePrim("/S", "Shader")
    assert not shader.CanApplyAPI(Usd.SchemaRegistry().GetTypeFromSchemaTypeName("LightVolumeAPI"))


def test_fallbacks_without_plugin_values():
    # get_input falls back to the schema's values even for an attribute-less prim
    stage = Usd.Stage.CreateInMemory()
    prim = stage.DefinePrim("/V", "Xform")
    assert schema.get_input(prim, schema.VOXELS_PER_METER) == 3.0
    assert schema.get_input(prim, schema.BAKE) is True


def test_generated_files_are_fresh(tmp_path: Path):
    schema.generate(tmp_path)
    for name in ("generatedSchema.usda", "plugInfo.json"):
        fresh = (tmp_path / name).read_text()
        committed = (schema.SCHEMA_DIR / name).read_text()
        assert fresh == committed, f"schemas/{name} is stale: run python -m usdlightvol.usd.schema"


def test_package_ships_schema():
    assert (schema.SCHEMA_DIR / "plugInfo.json").is_file()
    assert usdlightvol.__version__
