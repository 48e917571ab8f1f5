"""Guides authored beside a bake so DCCs and usdview can show it (Sdf API, one change block).

Under the volume prim:
    Probes  UsdGeom.Points, purpose guide: one point per voxel centre in the volume's LOCAL
            space (it inherits the volume's transform), displayColor = tone-mapped L0,
            magenta where the voxel was inside geometry (validity 0).
    Grids   UsdVol.Volume with fields L0, L1r, L1g, L1b, validity, each an OpenVDBAsset child
            reading the bake's .vdb.  The VDB's grid transform already maps voxels to WORLD
            space, so Grids resets the transform stack (xformOpOrder = [!resetXformStack!])
            and does not inherit the volume's transform.  Purpose guide as well.
Neither is geometry for the baker (only meshes are), and both are hidden from final renders.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from typing import SupportsInt

import numpy as np
from pxr import Gf, Sdf, Vt

from usdlightvol.store import vdb as vdb_io
from usdlightvol.usd.volumes import LightVolume, as_resolution
from usdlightvol.views.preview import auto_exposure, filmic

INVALID_COLOUR = (1.0, 0.0, 1.0)  # magenta
PROBE_WIDTH = 0.3  # point diameter as a fraction of the smallest voxel side
FIELDS = {"L0": "float3", "L1r": "float3", "L1g": "float3", "L1b": "float3", "validity": "float"}
T = Sdf.ValueTypeNames


def _attr(spec: Sdf.PrimSpec, name: str, type_name, value, uniform: bool = False, **info) -> Sdf.AttributeSpec:
    attr = spec.attributes.get(name)
    if attr is None:
        attr = Sdf.AttributeSpec(spec, name, type_name, Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying)
    attr.default = value
    for k, v in info.items():
        attr.SetInfo(k, v)
    return attr


def _define(layer: Sdf.Layer, path: Sdf.Path, type_name: str) -> Sdf.PrimSpec:
    spec = Sdf.CreatePrimInLayer(layer, path)
    spec.specifier = Sdf.SpecifierDef
    spec.typeName = type_name
    return spec


def _vec3f_array(a: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, np.float32))


_TEMPLATE = Sdf.Path("/Template")


@functools.cache
def _template() -> Sdf.Layer:
    """/Template/Probes and /Template/Grids with every property and its metadata, values to be
    replaced: author_guides copies them whole (one C++ CopySpec, which also re-targets the
    field relationships) and sets the values that differ, 0.2 ms a volume instead of 0.9."""
    layer = Sdf.Layer.CreateAnonymous("guides.usda")
    spec = _define(layer, _TEMPLATE.AppendChild("Probes"), "Points")
    _attr(spec, "purpose", T.Token, "guide", uniform=True)
    for name, type_name in (("points", T.Point3fArray), ("widths", T.FloatArray), ("extent", T.Float3Array)):
        _attr(spec, name, type_name, type_name.defaultValue)
    _attr(spec, "primvars:displayColor", T.Color3fArray, Vt.Vec3fArray(), interpolation="vertex")
    path = _TEMPLATE.AppendChild("Grids")
    spec = _define(layer, path, "Volume")
    _attr(spec, "purpose", T.Token, "guide", uniform=True)
    _attr(spec, "xformOpOrder", T.TokenArray, Vt.TokenArray(["!resetXformStack!"]), uniform=True)
    for name, dtype in FIELDS.items():
        fpath = path.AppendChild(name)
        fspec = _define(layer, fpath, "OpenVDBAsset")
        _attr(fspec, "filePath", T.Asset, Sdf.AssetPath(""))
        _attr(fspec, "fieldName", T.Token, name)
        _attr(fspec, "fieldDataType", T.Token, dtype)
        if dtype == "float3":
            _attr(fspec, "vectorDataRoleHint", T.Token, "None")
        Sdf.RelationshipSpec(spec, f"field:{name}", custom=False).targetPathList.explicitItems = [fpath]
    return layer


def _copy(layer: Sdf.Layer, path: Sdf.Path) -> Sdf.PrimSpec:
    """The template's prim of path's name, copied whole to path (replacing what was there)."""
    Sdf.CopySpec(_template(), _TEMPLATE.AppendChild(path.name), layer, path)
    return layer.GetPrimAtPath(path)


def _set(spec: Sdf.PrimSpec, name: str, value) -> None:
    spec.attributes[name].default = value


def _box(lo, hi) -> Vt.Vec3fArray:
    return Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])


def author_guides(
    layer: Sdf.Layer,
    volume_path: str,
    resolution: Iterable[SupportsInt],
    L0: np.ndarray,
    validity: np.ndarray,
    vdb_asset: str,
    probes: bool = True,
    world: np.ndarray | None = None,
    exposure: float | None = None,
) -> list[str]:
    """Author <volume_path>/Probes (if probes) and <volume_path>/Grids into layer, each
    replaced whole (they are the bake's own prims).

    resolution: (Rx, Ry, Rz) voxels; L0: (N, 3) and validity: (N,) in flat voxel order (x
    fastest, N = Rx Ry Rz); vdb_asset: the .vdb asset path as authored on the volume
    (relative to layer).  world: the volume's (4, 4) local-to-world matrix, used only for
    the Grids extent (world space); omitted: no extent on Grids.  exposure: stops for the
    displayColor tone mapping (None: auto from L0; colours are linear, in [0, 1]).
    Returns the paths of the prims authored."""
    res = as_resolution(resolution)
    n = int(np.prod(res))
    L0 = np.asarray(L0, np.float64).reshape(-1, 3)
    valid = np.asarray(validity, np.float64).reshape(-1) > 0.5
    if len(L0) != n or len(valid) != n:
        raise ValueError(f"{volume_path}: {n} voxels for resolution {res}, got L0 {len(L0)}, validity {len(valid)}")
    base = Sdf.Path(volume_path)
    authored = []
    with Sdf.ChangeBlock():
        Sdf.CreatePrimInLayer(layer, base)  # an over unless the layer defines it
        if probes:
            centres = LightVolume(volume_path, np.eye(4), res).centres_local()
            width = PROBE_WIDTH / max(res)  # local units: the volume is the unit cube
            ev = auto_exposure(L0) if exposure is None else float(exposure)
            colour = np.where(valid[:, None], filmic(L0, ev), np.array(INVALID_COLOUR))
            spec = _copy(layer, base.AppendChild("Probes"))
            _set(spec, "points", _vec3f_array(centres))
            _set(spec, "widths", Vt.FloatArray.FromNumpy(np.full(n, width, np.float32)))
            _set(spec, "extent", _box(centres.min(axis=0) - width / 2, centres.max(axis=0) + width / 2))
            _set(spec, "primvars:displayColor", _vec3f_array(colour))
            authored.append(str(spec.path))
        path = base.AppendChild("Grids")
        spec = _copy(layer, path)
        if world is not None:
            c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
            w = c @ np.asarray(world)[:3, :3] + np.asarray(world)[3, :3]
            _attr(spec, "extent", T.Float3Array, _box(w.min(axis=0), w.max(axis=0)))
        for name in FIELDS:
            _set(layer.GetPrimAtPath(path.AppendChild(name)), "filePath", Sdf.AssetPath(vdb_asset))
            authored.append(str(path.AppendChild(name)))
        authored.append(str(path))
    return authored


def author_guides_from_vdb(
    layer: Sdf.Layer,
    volume_path: str,
    vdb_file: str,
    vdb_asset: str,
    probes: bool = True,
    world: np.ndarray | None = None,
) -> list[str]:
    """author_guides with resolution, L0 and validity read back from a written .vdb file."""
    data = vdb_io.read(vdb_file)
    return author_guides(layer, volume_path, data["resolution"], data["L0"], data["validity"], vdb_asset, probes, world)
