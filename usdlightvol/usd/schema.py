"""The codeless LightVolumeAPI / PointLightVolumeAPI schemas: registration and names.

The schema files live in the repository's `schemas/` folder (shipped inside the package as
`usdlightvol/usd/schemas`, a link to the top-level schemas/).  `import usdlightvol` registers them with `Plug.Registry`; DCCs and
usdview find them through `PXR_PLUGINPATH_NAME=<that folder>`.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from pxr import Plug

SCHEMA_DIR = Path(__file__).resolve().parent / "schemas"

LIGHT_VOLUME_API = "LightVolumeAPI"
POINT_LIGHT_VOLUME_API = "PointLightVolumeAPI"

# Inputs read by the baker, with the schema's fallbacks (also used when the plugin is absent).
RESOLUTION = "lightVolume:resolution"
ADAPTIVE = "lightVolume:adaptiveResolution"
VOXELS_PER_METER = "lightVolume:voxelsPerMeter"
BAKE = "lightVolume:bake"
RESOLUTION_MODE = "lightVolume:resolutionMode"
RESOLUTION_MODES = ("uniform", "lighting")
VOXEL_BUDGET = "lightVolume:voxelBudget"
TARGET_RUNTIME_ERROR = "lightVolume:targetRuntimeError"
# Run-time and pack-time inputs (blending, tint, colour correction, deringing).
WEIGHT = "lightVolume:weight"
ADDITIVE = "lightVolume:additive"
COLOR = "lightVolume:color"
INTENSITY = "lightVolume:intensity"
SMOOTH_BLENDING = "lightVolume:smoothBlending"
EXPOSURE = "lightVolume:exposure"
SHADOWS = "lightVolume:shadows"
HIGHLIGHTS = "lightVolume:highlights"
DERING = "lightVolume:dering"
DERING_TOKENS = ("none", "vrc")
FALLBACKS: dict[str, Any] = {  # values of the declared USD types, as Get() returns them
    RESOLUTION: (16, 16, 16),
    ADAPTIVE: True,
    VOXELS_PER_METER: 3.0,
    BAKE: True,
    RESOLUTION_MODE: "uniform",
    VOXEL_BUDGET: 0,
    TARGET_RUNTIME_ERROR: 0.0,
    WEIGHT: 0.0,
    ADDITIVE: False,
    COLOR: (1.0, 1.0, 1.0),
    INTENSITY: 1.0,
    SMOOTH_BLENDING: 0.25,
    EXPOSURE: 0.0,
    SHADOWS: 0.0,
    HIGHLIGHTS: 0.0,
    DERING: "none",
}

# Outputs authored by the bake.
GENERATED = "lightVolume:generated"  # a child volume a "lighting" bake made (resolution.py)
BAKED_RESOLUTION = "lightVolume:bakedResolution"
WORLD_TO_LOCAL = "lightVolume:worldToLocal"
BAKED_ROTATION = "lightVolume:bakedRotation"
ATLAS_DERING = "lightVolume:atlas:dering"
ATLAS_FILE = "lightVolume:atlas:file"
UVW_MIN = "lightVolume:atlas:uvwMin"
UVW_SCALE = "lightVolume:atlas:uvwScale"
VDB_FILE = "lightVolume:vdb:file"
STAT_SAMPLES = "lightVolume:stats:samples"
STAT_RAYS = "lightVolume:stats:rays"
STAT_SECONDS = "lightVolume:stats:seconds"
STAT_INVALID = "lightVolume:stats:invalidVoxels"
STAT_MEAN_L0 = "lightVolume:stats:meanL0"
STAT_ERROR_L0 = "lightVolume:stats:errorL0"
STAT_ERROR_L1 = "lightVolume:stats:errorL1"
STAT_OPTIONS = "lightVolume:stats:options"  # the options that changed the numbers, "name=value ..."

PLV_RANGE = "pointLightVolume:range"
PLV_CUTOFF = "pointLightVolume:brightnessCutoff"
PLV_BAKED_SHADOWS = "pointLightVolume:bakedShadows"  # input: bake a shadow mask for this light
SHADOWS_SCALE = "lightVolume:shadowsScale"  # input: mask resolution / volume resolution

_registered = False


def register() -> None:
    """Register the schema plugin once per process (before the first stage is opened)."""
    global _registered
    if _registered:
        return
    Plug.Registry().RegisterPlugins(str(SCHEMA_DIR))
    _registered = True


def has_light_volume_api(prim) -> bool:
    """True when LightVolumeAPI is applied (works with or without the plugin registered)."""
    return LIGHT_VOLUME_API in prim.GetAppliedSchemas() or LIGHT_VOLUME_API in _listed(prim)


def has_point_light_volume_api(prim) -> bool:
    return POINT_LIGHT_VOLUME_API in prim.GetAppliedSchemas() or POINT_LIGHT_VOLUME_API in _listed(prim)


def is_generated(prim) -> bool:
    """True for a child volume a "lighting" bake authored (its inputs come from its parent)."""
    attr = prim.GetAttribute(GENERATED)
    return bool(attr and attr.HasAuthoredValue() and attr.Get())


def settings_prim(prim):
    """The prim whose run-time inputs apply to a volume: itself, or for a generated child the
    nearest ancestor volume that is not generated."""
    p = prim
    while is_generated(p):
        parent = p.GetParent()
        if not parent or not has_light_volume_api(parent):
            return p
        p = parent
    return p


def _listed(prim) -> list[str]:
    listop = prim.GetMetadata("apiSchemas")
    return list(listop.GetAddedOrExplicitItems()) if listop else []


def get_input(prim, name: str):
    """An input's authored value, else the schema fallback (even without the plugin)."""
    attr = prim.GetAttribute(name)
    if attr and attr.HasAuthoredValue():
        return attr.Get()
    if attr and attr.Get() is not None:
        return attr.Get()
    return FALLBACKS[name]


def generate(out_dir: Path) -> None:
    """Run usdGenSchema on schemas/schema.usda into out_dir and resolve plugInfo.json's
    CMake placeholders for a resource-only plugin (what the committed files hold)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "schema.usda"
        shutil.copyfile(SCHEMA_DIR / "schema.usda", src)
        subprocess.run(
            [sys.executable, "-m", "pxr.Usd.usdGenSchema", "-q", str(src), str(out_dir)],
            check=True,
            capture_output=True,
            text=True,
        )
    info = out_dir / "plugInfo.json"
    text = info.read_text()
    text = re.sub(r'"@PLUG_INFO_LIBRARY_PATH@"', '""', text)
    text = re.sub(r'"@PLUG_INFO_(RESOURCE_PATH|ROOT)@"', '"."', text)
    info.write_text(text)


if __name__ == "__main__":  # python -m usdlightvol.usd.schema  -> regenerate the committed files
    generate(SCHEMA_DIR)
    print("regenerated", SCHEMA_DIR)
