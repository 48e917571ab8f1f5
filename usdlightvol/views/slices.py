"""Pictures of a baked volume's voxels: slices of L0, of the L1 direction and of validity.

Reads the volume's authored .vdb (lightVolume:vdb:file), takes `count` evenly spaced slices
perpendicular to a local axis, and lays them out left to right, top to bottom in one PNG per
quantity, each voxel an upscaled block of pixels (nearest neighbour) so voxels stay visible.

Each slice is seen from the + side of its axis (local axes of the volume):  axis 'y': x to
the right, +z downwards;  axis 'x': -z to the right, y up;  axis 'z': x to the right, y up.
Slices are ordered along the axis from - to + (reading order).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pxr import Usd

from usdlightvol.errors import BakeError
from usdlightvol.store import vdb
from usdlightvol.usd import schema
from usdlightvol.usd.stage import open_stage
from usdlightvol.usd.volumes import slug
from usdlightvol.usd.writeback import AtomicFiles, output_path, stage_files
from usdlightvol.views.preview import LUMA, auto_exposure, tonemap, write_image8

AXES = {"x": 0, "y": 1, "z": 2}
TILE_PIXELS = 160  # default: a slice's longer side is about this many pixels
GAP = 2  # pixels between tiles


def read_volume_grids(stage: Usd.Stage | str | os.PathLike, volume_prim_path: str) -> dict:
    """vdb.read() of the volume's authored lightVolume:vdb:file (BakeError if not baked)."""
    st = stage if isinstance(stage, Usd.Stage) else open_stage(os.fspath(stage))
    prim = st.GetPrimAtPath(volume_prim_path)
    if not prim:
        raise BakeError(f"{volume_prim_path}: no such prim")
    attr = prim.GetAttribute(schema.VDB_FILE)
    asset = attr.Get() if attr else None
    if not asset or not asset.path:
        raise BakeError(f"{volume_prim_path}: not baked (no {schema.VDB_FILE})")
    if not asset.resolvedPath:
        raise BakeError(f"{volume_prim_path}: {asset.path} not found")
    return vdb.read(asset.resolvedPath)


def _grid(flat: np.ndarray, resolution) -> np.ndarray:
    """(N, C) flat x-fastest -> (Rz, Ry, Rx, C)."""
    rx, ry, rz = resolution
    return flat.reshape(rz, ry, rx, -1)


def _slice_images(vol: np.ndarray, axis: int, which: np.ndarray) -> list[np.ndarray]:
    """(Rz, Ry, Rx, C) -> images (rows, cols, C) of the chosen slices, oriented as in the module doc."""
    if axis == 1:  # rows z (top = -z), cols x
        return [vol[:, k, :, :] for k in which]
    if axis == 2:  # rows y (top = +y), cols x
        return [vol[k, ::-1, :, :] for k in which]
    return [vol[::-1, ::-1, k, :].transpose(1, 0, 2) for k in which]  # rows y (top +y), cols -z


def _mosaic(tiles: list[np.ndarray], scale: int, background: float = 0.12) -> np.ndarray:
    """Tiles (r, c, 3) of equal size, upscaled by `scale` (nearest), in a near-square grid."""
    r, c, _ = tiles[0].shape
    n = len(tiles)
    cols = int(np.ceil(np.sqrt(n * r / max(c, 1))))
    cols = max(1, min(n, cols))
    rows = int(np.ceil(n / cols))
    th, tw = r * scale, c * scale
    out = np.full((rows * th + (rows + 1) * GAP, cols * tw + (cols + 1) * GAP, 3), background)
    for i, t in enumerate(tiles):
        y0 = GAP + (i // cols) * (th + GAP)
        x0 = GAP + (i % cols) * (tw + GAP)
        out[y0 : y0 + th, x0 : x0 + tw] = np.repeat(np.repeat(t, scale, axis=0), scale, axis=1)
    return out


def l1_direction_colour(L1: np.ndarray) -> np.ndarray:
    """(N, 3, 3) L1 -> (N, 3) colours 0.5 + 0.5 * unit(L1 of luminance); grey where L1 is ~0."""
    v = np.einsum("c,ncj->nj", LUMA, L1)
    mag = np.linalg.norm(v, axis=1, keepdims=True)
    tiny = mag[:, 0] <= 1e-12 * max(float(mag.max(initial=0.0)), 1e-300)
    d = np.where(tiny[:, None], 0.0, v / np.maximum(mag, 1e-300))
    return 0.5 + 0.5 * d


def write_slices(
    stage: Usd.Stage | str | os.PathLike,
    volume_prim_path: str,
    out_dir_or_prefix: str | os.PathLike,
    axis: str = "y",
    count: int | None = None,
    exposure: float | None = None,
    pixels_per_voxel: int | None = None,
) -> list[str]:
    """Write slice mosaics of a baked volume; returns the PNG paths [L0, L1 direction, validity].

    out_dir_or_prefix: an existing folder (files named <prim path slug>.L0.png, ...) or a
    prefix ('shots/vol' -> shots/vol.L0.png, ...).  axis: local axis the slices are
    perpendicular to ('x', 'y' or 'z').  count: number of slices, evenly spaced (None: every
    slice, at most 16).  exposure: stops for the L0 tone mapping (None: auto from L0).
    pixels_per_voxel: upscale factor (None: a slice's long side ~TILE_PIXELS pixels).
    L0 is tone mapped (ACES fit, sRGB); the L1 direction is 0.5 + 0.5 * unit(L1 of luminance)
    in world axes (grey: no direction); validity is white for valid, magenta for invalid
    (inside-geometry) voxels."""
    if axis not in AXES:
        raise BakeError(f"axis must be one of x, y, z; got {axis!r}")
    st = stage if isinstance(stage, Usd.Stage) else open_stage(os.fspath(stage))
    grids = read_volume_grids(st, volume_prim_path)
    res = tuple(int(r) for r in grids["resolution"])
    a = AXES[axis]
    n_axis = res[a]
    count = min(n_axis, 16) if count is None else int(np.clip(count, 1, n_axis))
    which = np.unique(np.round((np.arange(count) + 0.5) / count * n_axis - 0.5).astype(np.int64))
    dims = [res[i] for i in range(3) if i != a]
    scale = pixels_per_voxel or max(1, TILE_PIXELS // max(dims))

    L0 = grids["L0"].astype(np.float64)
    ev = auto_exposure(L0) if exposure is None else float(exposure)
    quantities = {
        "L0": tonemap(L0, ev),
        "L1dir": l1_direction_colour(grids["L1"].astype(np.float64)),
        "validity": np.where((grids["validity"] > 0.5)[:, None], np.ones(3), np.array([1.0, 0.0, 1.0])),
    }
    out = Path(out_dir_or_prefix)
    prefix = out / slug(volume_prim_path) if out.is_dir() else out
    if not prefix.parent.is_dir():
        raise BakeError(f"{prefix.parent}: output folder does not exist")
    paths = [f"{prefix}.{name}.png" for name in quantities]
    protected = stage_files(st)
    finals = [output_path(path, "slice", protected) for path in paths]
    with AtomicFiles() as files:  # all three, or none
        for final, colours in zip(finals, quantities.values()):
            write_image8(files.reserve(final), _mosaic(_slice_images(_grid(colours, res), a, which), scale))
    return paths
