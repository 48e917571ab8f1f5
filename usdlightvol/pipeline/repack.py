"""`usdlightvol pack`: re-pack a baked stage's atlas from its VDB files, no tracing.

The SH islands go through store/pack.py (colour correction and deringing, as a bake packs them);
each volume's shadow mask comes from its VDB (grids shadow0..3; slots without a grid are 1) and
is packed with the SH islands in one packing, and the volume's shadowUvwMin / shadowUvwScale are
re-authored.  The blur the bake used is re-applied: lightVolume:atlas:shadowBlur when authored,
else whichever of the raw and the blurred mask the old atlas holds.  A volume with shadow UVWs
whose VDB has no mask, or one that is not the atlas's (kept results of a partial re-bake), keeps
the old atlas's island as it is, with a warning; a volume without shadow UVWs gets no mask.
The stage's root layer is re-authored atomically."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd

from usdlightvol.errors import BakeError
from usdlightvol.pipeline.destination import data_stem
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import shadowatlas, vdb
from usdlightvol.store.pack import HALF_TOLERANCE, build, dering_token
from usdlightvol.store.slots import SLOTS
from usdlightvol.usd import schema
from usdlightvol.usd.inputs import volume_settings
from usdlightvol.usd.volumes import as_resolution

log = logging.getLogger("usdlightvol")


@dataclass
class PackResult:
    """What `pack` wrote."""

    layer: str  # the layer re-authored
    atlas_file: str  # absolute path of the atlas written
    atlas_size: tuple[int, int, int]
    fill_ratio: float  # island texels / atlas texels
    volumes: list[dict]  # per volume: path, resolution, dering, shadow (mask resolution and
    #                               blur, or None)
    warnings: list[str] = field(default_factory=list)


def _old_image(prim: Usd.Prim, cache: dict) -> np.ndarray | None:
    """The atlas image the volume points at now (read once per file), or None when unreadable."""
    asset = prim.GetAttribute(schema.ATLAS_FILE).Get()
    path = getattr(asset, "resolvedPath", "")
    if path not in cache:
        try:
            cache[path] = atlas_io.read(path) if path else None
        except Exception:  # unreadable: the VDBs alone decide
            cache[path] = None
    return cache[path]


def volume_mask(
    prim: Usd.Prim, data: dict, old: np.ndarray | None, warnings: list[str]
) -> tuple[tuple[int, int, int], np.ndarray, bool] | None:
    """(mask resolution, values (N, 4) as the atlas stores them, blurred?) of a baked volume with
    authored shadow UVWs, from its VDB's shadow grids (vdb.read data), checked against the old
    atlas image `old`; None: no mask (no shadow UVWs authored: the last bake left none).

    The VDB's raw mask is used (blurred when lightVolume:atlas:shadowBlur says so or, unrecorded,
    when the old atlas holds the blurred one) unless the old atlas holds a different mask (a volume
    kept by a re-bake that gave it a fresh mask but kept its .vdb): then that island is kept."""
    entry = shadowatlas.uvw(prim)
    if entry is None:
        return None
    held, res_held = None, (0, 0, 0)  # the old atlas's island and its resolution, when it has one
    res_attr = prim.GetAttribute(shadowatlas.SHADOW_RESOLUTION)
    if old is not None and res_attr and res_attr.HasAuthoredValue():
        res_held = as_resolution(res_attr.Get())
        try:
            held = shadowatlas.island(old, entry)
        except BakeError:
            held = None
        if held is not None and len(held) != int(np.prod(res_held)):
            held = None
    attr = prim.GetAttribute(shadowatlas.SHADOW_BLUR)
    recorded = bool(attr.Get()) if attr and attr.HasAuthoredValue() else None

    def off(v: np.ndarray) -> float:  # largest difference from the old atlas's texels
        if held is None or held.shape != v.shape:
            return np.inf
        return float(np.abs(held - v.astype(np.float16).astype(np.float32)).max())

    if "shadow" in data:
        res = as_resolution(data["shadow_resolution"])
        raw = np.ones((int(np.prod(res)), SLOTS))
        for slot, (values, _) in data["shadow"].items():
            if 0 <= slot < SLOTS:
                raw[:, slot] = values
        blurred = shadowatlas.blur(raw, res)
        blur = recorded if recorded is not None else off(blurred) < off(raw)
        values = blurred if blur else raw
        if held is None or off(values) <= HALF_TOLERANCE:
            return res, values, blur
        warnings.append(
            f"{prim.GetPath()}: its VDB's shadow mask is not the one in the atlas (a volume kept by a "
            "re-bake?); the atlas's mask is kept as it is"
        )
        return res_held, held, bool(recorded)
    if held is None:
        warnings.append(
            f"{prim.GetPath()}: its VDB has no shadow mask and the old atlas cannot give it; "
            "the volume is unshadowed now (re-bake it)"
        )
        return None
    warnings.append(f"{prim.GetPath()}: its VDB has no shadow mask; the old atlas's mask is kept as it is")
    return res_held, held, bool(recorded)


def pack(stage_path: str | os.PathLike, dering: bool | None = None) -> PackResult:
    """Re-pack a baked stage's atlas from its VDB files (no tracing) and author the atlas
    attributes into its root layer; the atlas goes beside it (<stem>.lightvolumes.exr, the stem of
    destination.data_stem)."""
    from usdlightvol.runtime.evaluate import baked_volumes
    from usdlightvol.usd.stage import open_stage
    from usdlightvol.usd.writeback import (
        AtomicFiles,
        author_volume,
        check_replaceable,
        export_layer,
        output_lock,
        relative_asset,
    )

    layer_path = Path(os.fspath(stage_path)).resolve()
    st = open_stage(str(layer_path))
    prims = baked_volumes(st)
    if not prims:
        raise BakeError(f"{layer_path}: no baked light volumes to pack (run `usdlightvol bake` first)")
    items = []
    masks: dict[str, tuple] = {}
    warnings: list[str] = []
    old_images: dict[str, np.ndarray | None] = {}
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
        items.append(
            (
                str(prim.GetPath()),
                as_resolution(data["resolution"]),
                data["L0"].astype(np.float64),
                data["L1"].astype(np.float64),
                settings,
                dering_token(settings, dering, previous),
            )
        )
        old = _old_image(prim, old_images) if shadowatlas.uvw(prim) is not None else None
        mask = volume_mask(prim, data, old, warnings)
        if mask is not None:
            masks[str(prim.GetPath())] = mask
    at = build(items)
    at, mask_uvw = shadowatlas.add_islands(at, [(res, values) for res, values, _ in masks.values()])
    mask_entries = dict(zip(masks, mask_uvw))
    for w in warnings:
        log.warning(w)
    atlas_path = layer_path.parent / f"{data_stem(layer_path)}.lightvolumes.exr"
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
                        values: dict[str, tuple[Sdf.ValueTypeName, object]] = {
                            schema.ATLAS_FILE: (T.Asset, relative_asset(atlas_path, layer_path.parent)),
                            schema.UVW_MIN: (T.Float3Array, [u[0] for u in entry]),
                            schema.UVW_SCALE: (T.Float3Array, [u[1] for u in entry]),
                            schema.ATLAS_DERING: (T.Token, d),
                        }
                        if path in masks:
                            res, _, blur = masks[path]
                            values.update(shadowatlas.volume_values(res, mask_entries[path], blur=blur))
                        else:
                            shadowatlas.clear(layer, path)
                        author_volume(layer, path, values)
                tmp = files.reserve(layer_path)
                export_layer(layer, tmp, layer_path)
        finally:
            layer.Reload(force=True)
    D, H, W, _ = at.image.shape
    shadow = {p: {"resolution": list(m[0]), "blur": m[2]} for p, m in masks.items()}
    return PackResult(
        str(layer_path),
        str(atlas_path),
        (W, H, D),
        at.fill_ratio,
        [
            {"path": p, "resolution": list(r), "dering": d, "shadow": shadow.get(p)}
            for (p, r, *_), d in zip(items, at.dering)
        ],
        warnings,
    )
