"""Schema-typed checks of the inputs a bake reads, before the scene is read.

USD reports an attribute's type from the schema definition even when a layer authored it with
another type (`string lightVolume:resolution = "444"`), and `Get()` then returns the authored
value as is: the bake would reinterpret it.  Here the type *authored* (the strongest spec that
holds a value) is compared with the schema's declared type, and values are checked for range,
so a wrong input is one BakeError naming the prim, the attribute, the type found and the type
expected (or the value and the range).

Accepted types: the declared one; for floating-point inputs any precision (half, float,
double); for colours any three-component floating type (color3f, float3, double3, ...).
Integers, booleans and strings are never read as numbers, and int3 is never read from floats.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from usdlightvol.errors import BakeError
from usdlightvol.usd import schema
from usdlightvol.usd.schema import PLV_BAKED_SHADOWS as BAKED_SHADOWS
from usdlightvol.usd.schema import SHADOWS_SCALE

_FLOATS = ("float", "double", "half")
MAX_RANGE = 1e18  # pointLightVolume:range: its square must fit a float32
_COLOURS = ("color3f", "color3d", "color3h", "float3", "double3", "half3")

# attribute -> (accepted authored type names, the declared type shown in errors)
VOLUME_INPUTS: dict[str, tuple[tuple[str, ...], str]] = {
    schema.RESOLUTION: (("int3",), "int3"),
    schema.ADAPTIVE: (("bool",), "bool"),
    schema.VOXELS_PER_METER: (_FLOATS, "float"),
    schema.BAKE: (("bool",), "bool"),
    schema.RESOLUTION_MODE: (("token",), "token"),
    schema.VOXEL_BUDGET: (("int", "int64", "uint", "uint64"), "int"),
    schema.TARGET_RUNTIME_ERROR: (_FLOATS, "float"),
    schema.WEIGHT: (_FLOATS, "float"),
    schema.ADDITIVE: (("bool",), "bool"),
    schema.COLOR: (_COLOURS, "color3f"),
    schema.INTENSITY: (_FLOATS, "float"),
    schema.SMOOTH_BLENDING: (_FLOATS, "float"),
    schema.EXPOSURE: (_FLOATS, "float"),
    schema.SHADOWS: (_FLOATS, "float"),
    schema.HIGHLIGHTS: (_FLOATS, "float"),
    schema.DERING: (("token",), "token"),
    SHADOWS_SCALE: (_FLOATS, "float"),
}

LIGHT_INPUTS: dict[str, tuple[tuple[str, ...], str]] = {
    "inputs:intensity": (_FLOATS, "float"),
    "inputs:exposure": (_FLOATS, "float"),
    "inputs:diffuse": (_FLOATS, "float"),
    "inputs:color": (_COLOURS, "color3f"),
    "inputs:normalize": (("bool",), "bool"),
    "inputs:enableColorTemperature": (("bool",), "bool"),
    "inputs:colorTemperature": (_FLOATS, "float"),
    "inputs:radius": (_FLOATS, "float"),
    "inputs:width": (_FLOATS, "float"),
    "inputs:height": (_FLOATS, "float"),
    "inputs:length": (_FLOATS, "float"),
    "inputs:angle": (_FLOATS, "float"),
    "treatAsPoint": (("bool",), "bool"),
    "inputs:shaping:cone:angle": (_FLOATS, "float"),
    "inputs:shaping:cone:softness": (_FLOATS, "float"),
    "inputs:shaping:focus": (_FLOATS, "float"),
    "inputs:shaping:focusTint": (_COLOURS, "color3f"),
}

POINT_LIGHT_INPUTS: dict[str, tuple[tuple[str, ...], str]] = {
    schema.PLV_RANGE: (_FLOATS, "float"),
    schema.PLV_CUTOFF: (_FLOATS, "float"),
    BAKED_SHADOWS: (("bool",), "bool"),
}


def authored_type(attr: Usd.Attribute, time: Usd.TimeCode) -> str | None:
    """The type name of the strongest spec that holds a value for attr (None: none authored)."""
    for spec in attr.GetPropertyStack(time):
        layer = spec.layer
        if spec.HasDefaultValue() or layer.GetNumTimeSamplesForPath(spec.path) > 0:
            return str(spec.typeName)
    return None


def _checked(prim: Usd.Prim, name: str, accepted: tuple[str, ...], declared: str, time: Usd.TimeCode) -> Any:
    """The authored value of prim.name after its type check, or None when not authored."""
    attr = prim.GetAttribute(name)
    if not attr:
        return None
    found = authored_type(attr, time)
    if found is None:
        return None
    if found not in accepted:
        raise BakeError(f"{prim.GetPath()}: {name} is authored as {found}; the schema declares {declared}")
    value = attr.Get(time)
    if value is None:
        return None
    if declared == "float" and not math.isfinite(float(value)):
        raise BakeError(f"{prim.GetPath()}: {name} is not finite ({value})")
    if declared == "color3f" and not all(math.isfinite(float(c)) for c in value):
        raise BakeError(f"{prim.GetPath()}: {name} is not finite ({tuple(value)})")
    return value


def check_volume(prim: Usd.Prim, time: Usd.TimeCode = Usd.TimeCode.Default()) -> None:
    """Type and range checks of a LightVolumeAPI prim's inputs (BakeError naming it)."""
    values = {name: _checked(prim, name, acc, decl, time) for name, (acc, decl) in VOLUME_INPUTS.items()}
    res = values[schema.RESOLUTION]
    if res is not None and min(res) < 1:
        raise BakeError(f"{prim.GetPath()}: {schema.RESOLUTION} must be three integers >= 1, got {tuple(res)}")
    vpm = values[schema.VOXELS_PER_METER]
    if vpm is not None and not vpm > 0:
        raise BakeError(f"{prim.GetPath()}: {schema.VOXELS_PER_METER} must be > 0, got {vpm}")
    for name in (schema.INTENSITY, schema.SMOOTH_BLENDING):
        v = values[name]
        if v is not None and v < 0:
            raise BakeError(f"{prim.GetPath()}: {name} must be >= 0, got {v}")
    colour = values[schema.COLOR]
    if colour is not None and min(colour) < 0:
        raise BakeError(f"{prim.GetPath()}: {schema.COLOR} has a negative component ({tuple(colour)})")
    for name in (schema.EXPOSURE, schema.SHADOWS, schema.HIGHLIGHTS):
        v = values[name]
        if v is not None and abs(v) > 64:
            raise BakeError(f"{prim.GetPath()}: {name} must be within [-64, 64] stops, got {v}")
    dering = values[schema.DERING]
    if dering is not None and str(dering) not in schema.DERING_TOKENS:
        raise BakeError(
            f"{prim.GetPath()}: {schema.DERING} must be one of {', '.join(schema.DERING_TOKENS)}, got {str(dering)!r}"
        )
    mode = values[schema.RESOLUTION_MODE]
    if mode is not None and str(mode) not in schema.RESOLUTION_MODES:
        raise BakeError(
            f"{prim.GetPath()}: {schema.RESOLUTION_MODE} must be one of {', '.join(schema.RESOLUTION_MODES)}, "
            f"got {str(mode)!r}"
        )
    budget = values[schema.VOXEL_BUDGET]
    if budget is not None and int(budget) < 0:
        raise BakeError(
            f"{prim.GetPath()}: {schema.VOXEL_BUDGET} must be >= 0 (0: a quarter of the grid), got {budget}"
        )
    target = values[schema.TARGET_RUNTIME_ERROR]
    if target is not None and not 0 <= target < 1:
        raise BakeError(
            f"{prim.GetPath()}: {schema.TARGET_RUNTIME_ERROR} must be in [0, 1) (a fraction: 0.02 = 2%), got {target}"
        )
    if str(mode) == "lighting" and values[schema.ADDITIVE]:
        raise BakeError(
            f'{prim.GetPath()}: {schema.RESOLUTION_MODE} "lighting" is for regular volumes; an additive volume\'s '
            'generated children would add its light twice (set it to "uniform")'
        )
    scale = values[SHADOWS_SCALE]
    if scale is not None and not (math.isfinite(scale) and scale > 0):
        raise BakeError(f"{prim.GetPath()}: {SHADOWS_SCALE} must be > 0 and finite, got {scale}")


def volume_settings(prim: Usd.Prim, time: Usd.TimeCode = Usd.TimeCode.Default()) -> dict[str, Any]:
    """The run-time and pack-time inputs of a volume after check_volume: name -> value with the
    schema's fallbacks (floats as float, colour as a (3,) tuple, dering as str; None for an
    unauthored dering, which the bake's or pack's --dering decides).  A generated child
    (schema.is_generated) reads them from its parent volume, smoothBlending from itself."""
    check_volume(prim, time)
    own = prim
    prim = schema.settings_prim(prim)
    if prim != own:
        check_volume(prim, time)
    out: dict[str, Any] = {}
    for name in (
        schema.WEIGHT,
        schema.ADDITIVE,
        schema.COLOR,
        schema.INTENSITY,
        schema.SMOOTH_BLENDING,
        schema.EXPOSURE,
        schema.SHADOWS,
        schema.HIGHLIGHTS,
        schema.DERING,
    ):
        acc, decl = VOLUME_INPUTS[name]
        v = _checked(own if name == schema.SMOOTH_BLENDING else prim, name, acc, decl, time)
        if v is None and name == schema.DERING:
            out[name] = None
            continue
        v = schema.FALLBACKS[name] if v is None else v
        out[name] = (
            tuple(float(c) for c in v)
            if name == schema.COLOR
            else bool(v)
            if name == schema.ADDITIVE
            else str(v)
            if name == schema.DERING
            else float(v)
        )
    return out


def check_light(prim: Usd.Prim, time: Usd.TimeCode = Usd.TimeCode.Default()) -> None:
    """Type, finiteness and sign checks of a UsdLux light's inputs (and its PointLightVolumeAPI
    inputs); a negative emission (intensity * 2^exposure * color * diffuse) is refused: a bake
    cannot subtract light, and leaving the light out silently would be wrong too."""
    table = dict(LIGHT_INPUTS)
    if schema.has_point_light_volume_api(prim):
        table.update(POINT_LIGHT_INPUTS)
    values = {name: _checked(prim, name, acc, decl, time) for name, (acc, decl) in table.items()}
    light = UsdLux.LightAPI(prim)
    parts = {
        "inputs:intensity": light.GetIntensityAttr(),
        "inputs:exposure": light.GetExposureAttr(),
        "inputs:color": light.GetColorAttr(),
        "inputs:diffuse": light.GetDiffuseAttr(),
    }
    got: dict[str, Any] = {
        n: values[n] if values[n] is not None else (a.Get(time) if a else None) for n, a in parts.items()
    }
    if any(v is None for v in got.values()):
        return  # the light readers decide about missing inputs
    for name in ("inputs:intensity", "inputs:diffuse"):
        if float(got[name]) < 0:
            raise BakeError(
                f"{prim.GetPath()}: {name} is negative ({float(got[name]):g}); light cannot be subtracted by a bake"
            )
    colour = np.array(got["inputs:color"], np.float64)
    if np.any(colour < 0):
        raise BakeError(
            f"{prim.GetPath()}: inputs:color has a negative component ({tuple(colour.tolist())}); "
            "light cannot be subtracted by a bake"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        emission = (
            np.float64(got["inputs:intensity"])
            * np.exp2(np.float64(got["inputs:exposure"]))
            * np.float64(got["inputs:diffuse"])
        )
    if not np.isfinite(emission):
        raise BakeError(
            f"{prim.GetPath()}: emission intensity * 2^exposure * diffuse is not finite "
            f"({float(got['inputs:intensity']):g} * 2^{float(got['inputs:exposure']):g})"
        )
    for name in (schema.PLV_RANGE, schema.PLV_CUTOFF):
        v = values.get(name)
        if v is not None and v < 0:
            raise BakeError(f"{prim.GetPath()}: {name} must be >= 0, got {v}")
    rng = values.get(schema.PLV_RANGE)
    if rng is not None and rng > MAX_RANGE:
        raise BakeError(
            f"{prim.GetPath()}: {schema.PLV_RANGE} must be <= {MAX_RANGE:g} stage units (its square is "
            f"packed as a 32-bit float), got {rng:g}"
        )


def check_stage(stage: Usd.Stage, time: Usd.TimeCode = Usd.TimeCode.Default()) -> None:
    """check_volume on every LightVolumeAPI prim and check_light on every visible UsdLux light
    (active prims, instance proxies included)."""
    for prim in stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        if schema.has_light_volume_api(prim):
            check_volume(prim, time)
        elif (
            prim.HasAPI(UsdLux.LightAPI) and UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible
        ):
            check_light(prim, time)
