"""Packing the atlas: per-volume colour correction and deringing, and `usdlightvol pack`.

The VDB files keep the raw baked SH; the atlas carries what the runtime should show: each
volume's values colour-corrected (colour.py: lightVolume:exposure, :shadows, :highlights) and
then deringed when its lightVolume:dering is "vrc" (unauthored: the bake's or the pack's
--dering decides, and a re-pack keeps what was applied before, lightVolume:atlas:dering).
`pack(stage)` re-builds the atlas from the VDBs after such a change, without re-baking, and
re-authors the atlas attributes of every baked volume in the stage's root layer (atomically).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd

from . import atlas as atlas_io
from . import colour, schema, sh, vdb
from .errors import BakeError
from .inputs import volume_settings


def dering_token(settings: dict, default: bool | None, previous: str | None = None) -> str:
    """The deringing to apply: the authored input, else the --dering default when given, else
    what was applied before, else none."""
    if settings.get(schema.DERING) is not None:
        return settings[schema.DERING]
    if default is not None:
        return "vrc" if default else "none"
    return previous if previous in schema.DERING_TOKENS else "none"


def prepared(L0: np.ndarray, L1: np.ndarray, settings: dict, dering: str) -> tuple[np.ndarray, np.ndarray]:
    """The values the atlas stores for one volume: colour-corrected, then deringed ("vrc")."""
    c0, c1 = colour.correct(L0, L1, settings.get(schema.EXPOSURE, 0.0), settings.get(schema.SHADOWS, 0.0),
                            settings.get(schema.HIGHLIGHTS, 0.0))
    if dering == "vrc":
        c1 = sh.dering(c0, c1)
    return c0, c1


def build(volumes: list[tuple[str, tuple[int, int, int], np.ndarray, np.ndarray, dict, str]]) -> atlas_io.Atlas:
    """volumes: (prim path, resolution, raw L0, raw L1, settings, dering token) -> the Atlas."""
    items = [(path, res, *prepared(L0, L1, s, d)) for path, res, L0, L1, s, d in volumes]
    at = atlas_io.build(items)
    at.dering = [d for *_, d in volumes]
    return at


@dataclass
class PackResult:
    """What `pack` wrote."""
    layer: str                    # the layer re-authored
    atlas_file: str               # absolute path of the atlas written
    atlas_size: tuple[int, int, int]
    fill_ratio: float             # island texels / atlas texels
    volumes: list[dict]           # per volume: path, resolution, dering


def pack(stage_path: str | os.PathLike, dering: bool | None = None) -> PackResult:
    """Re-pack a baked stage's atlas from its VDB files (no tracing) and author the atlas
    attributes into its root layer; the atlas goes beside it (<stem>.lightvolumes.exr)."""
    from .evaluate import baked_volumes
    from .stageio import open_stage
    from .writeback import AtomicFiles, author_volume, check_replaceable, output_lock, relative_asset

    layer_path = Path(os.fspath(stage_path)).resolve()
    st = open_stage(str(layer_path))
    prims = baked_volumes(st)
    if not prims:
        raise BakeError(f"{layer_path}: no baked light volumes to pack (run `usdlightvol bake` first)")
    items = []
    for prim in prims:
        asset = prim.GetAttribute(schema.VDB_FILE).Get() if prim.GetAttribute(schema.VDB_FILE) else None
        if not isinstance(asset, Sdf.AssetPath) or not asset.resolvedPath:
            raise BakeError(f"{prim.GetPath()}: {schema.VDB_FILE} is missing or not found; re-bake this volume")
        try:
            data = vdb.read(asset.resolvedPath)
        except (RuntimeError, KeyError, OSError, ValueError) as e:
            raise BakeError(f"{prim.GetPath()}: cannot read {asset.resolvedPath}: {e}") from None
        settings = volume_settings(prim)
        prev_attr = prim.GetAttribute(schema.ATLAS_DERING)
        previous = str(prev_attr.Get()) if prev_attr and prev_attr.HasAuthoredValue() else None
        items.append((str(prim.GetPath()), tuple(int(r) for r in data["resolution"]),
                      data["L0"].astype(np.float64), data["L1"].astype(np.float64), settings,
                      dering_token(settings, dering, previous)))
    at = build(items)
    atlas_path = layer_path.parent / f"{layer_path.stem}.lightvolumes.exr"
    check_replaceable(atlas_path)
    check_replaceable(layer_path, "input layer")
    layer = st.GetRootLayer()
    T = Sdf.ValueTypeNames
    with output_lock(layer_path):
        try:
            with AtomicFiles() as files:
                atlas_io.write(files.reserve(atlas_path), at)
                with Sdf.ChangeBlock():
                    for (path, *_), entry, d in zip(items, at.entries, at.dering):
                        author_volume(layer, path, {
                            schema.ATLAS_FILE: (T.Asset, relative_asset(atlas_path, layer_path.parent)),
                            schema.UVW_MIN: (T.Float3Array, [u[0] for u in entry]),
                            schema.UVW_SCALE: (T.Float3Array, [u[1] for u in entry]),
                            schema.ATLAS_DERING: (T.Token, d)})
                tmp = files.reserve(layer_path)
                if not layer.Export(tmp):
                    raise BakeError(f"{layer_path}: cannot write layer")
        finally:
            layer.Reload(force=True)
    D, H, W, _ = at.image.shape
    return PackResult(str(layer_path), str(atlas_path), (W, H, D), at.fill_ratio,
                      [{"path": p, "resolution": list(r), "dering": d} for (p, r, *_), d in zip(items, at.dering)])
