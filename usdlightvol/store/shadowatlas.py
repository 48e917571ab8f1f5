"""Shadow masks in the atlas, their UVW transform on the volume, and their run-time lookup.

Each volume's mask (shadowmask.VolumeMask, channel s = the light of shadow slot s) is one more
RGBA half-float island of the stage's atlas, with one voxel of edge padding like the SH
islands: `add_islands` cuts the SH islands out of the SH atlas and packs them together with the
mask islands in one atlas.pack (one packing, so the fill ratio stays high), re-pointing the SH
UVW bounds at their new places.  Bounds
lie on texel faces as for the SH textures: island at padded corner p, size w, atlas size W:
shadowUvwMin = (p + 1) / W, shadowUvwScale = w / W, so mask voxel centres are texel centres.

Run time (evaluate): uvw = shadowUvwMin + saturate(local + 0.5) * shadowUvwScale, sampled
trilinearly; a shadowed light's factor is the channel of its slot; outside every volume, in a
volume without a mask, and for lights without a slot the factor is 1.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from typing import SupportsInt

import numpy as np
from pxr import Sdf, Usd

from usdlightvol.errors import BakeError
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store.slots import SLOTS

SHADOW_RESOLUTION = "lightVolume:shadows:resolution"
SHADOW_UVW_MIN = "lightVolume:atlas:shadowUvwMin"
SHADOW_UVW_SCALE = "lightVolume:atlas:shadowUvwScale"
SHADOW_BLUR = "lightVolume:atlas:shadowBlur"  # output: the atlas mask is the blurred VDB mask
OUTPUTS = (SHADOW_RESOLUTION, SHADOW_UVW_MIN, SHADOW_UVW_SCALE, SHADOW_BLUR)


def _mask_grid(res, values: np.ndarray) -> np.ndarray:
    """(Rz+2, Ry+2, Rx+2, 4) half-rounded float32 padded island of a mask (N, 4) in [0, 1]."""
    rx, ry, rz = res
    half = np.clip(np.nan_to_num(np.asarray(values, np.float64), nan=1.0), 0.0, 1.0).astype(np.float16)
    return np.pad(half.reshape(rz, ry, rx, SLOTS), ((1, 1), (1, 1), (1, 1), (0, 0)), mode="edge").astype(np.float32)


def _sh_islands(atlas: atlas_io.Atlas) -> tuple[list[np.ndarray], list[list[int]]]:
    """The SH atlas's distinct padded islands (cut out of its image at their UVW bounds) and,
    per volume and texture, the index of its island."""
    D, H, W, _ = atlas.image.shape
    size = np.array([W, H, D], np.float64)
    islands: list[np.ndarray] = []
    at: dict[tuple, int] = {}
    refs = []
    for vol in atlas.entries:
        r = []
        for lo, sc in vol:
            p = np.rint(np.asarray(lo) * size - 1).astype(np.int64)
            w = np.rint(np.asarray(sc) * size).astype(np.int64) + 2
            key = (*p, *w)
            if key not in at:
                at[key] = len(islands)
                islands.append(atlas.image[p[2] : p[2] + w[2], p[1] : p[1] + w[1], p[0] : p[0] + w[0]])
            r.append(at[key])
        refs.append(r)
    return islands, refs


def add_islands(
    atlas: atlas_io.Atlas, masks: list[tuple[tuple[int, int, int], np.ndarray]]
) -> tuple[atlas_io.Atlas, list[tuple[np.ndarray, np.ndarray]]]:
    """(a new atlas holding the SH islands and the mask islands, (uvwMin, uvwScale) per mask).

    masks: (resolution (x, y, z), values (N, 4) in [0, 1], flat x-fastest).  The SH islands
    are cut out of the given atlas and re-packed together with the masks' in one atlas.pack
    (so the fill ratio stays that of one packing); identical islands are stored once.  The
    returned atlas's SH entries point at the same values, in their new places."""
    if not masks:
        return atlas, []
    sh_islands, sh_refs = _sh_islands(atlas)
    islands: list[np.ndarray] = []
    index: dict[bytes, int] = {}
    refs = []
    for res, values in masks:
        grid = _mask_grid(res, values)
        key = hashlib.sha1(grid.tobytes() + str(grid.shape).encode()).digest()
        if key not in index:
            index[key] = len(islands)
            islands.append(grid)
        refs.append(len(sh_islands) + index[key])
    every = sh_islands + islands
    positions, extent = atlas_io.pack([np.array([g.shape[2], g.shape[1], g.shape[0]]) for g in every])
    nW, nH, nD = (int(e) for e in extent)
    image = np.zeros((nD, nH, nW, 4), np.float32)
    for g, p in zip(every, positions):
        x, y, z = (int(v) for v in p)
        image[z : z + g.shape[0], y : y + g.shape[1], x : x + g.shape[2]] = g
    new = extent.astype(np.float64)
    entries = [
        [((positions[i] + 1) / new, (np.array(every[i].shape[2::-1], np.float64) - 2) / new) for i in vol]
        for vol in sh_refs
    ]
    mask_entries = [((positions[r] + 1) / new, np.array(res, np.float64) / new) for (res, _), r in zip(masks, refs)]
    island_voxels = sum(int(np.prod(g.shape[:3])) for g in every)
    return atlas_io.Atlas(image, entries, list(atlas.clamped), island_voxels, atlas.dering), mask_entries


def island(image: np.ndarray, entry: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(N, 4) flat x-fastest texels of the island at UVW bounds entry (uvwMin, uvwScale) of an
    atlas image (D, H, W, 4), padding excluded; BakeError when they do not lie on its texels."""
    D, H, W, _ = image.shape
    size = np.array([W, H, D], np.float64)
    lo = np.asarray(entry[0], np.float64) * size
    w = np.asarray(entry[1], np.float64) * size
    p, n = np.rint(lo).astype(np.int64), np.rint(w).astype(np.int64)
    if (
        np.any(np.abs(lo - p) > 1e-3)
        or np.any(np.abs(w - n) > 1e-3)
        or np.any(p < 1)
        or np.any(n < 1)
        or np.any(p + n > size - 1)
    ):
        raise BakeError(f"UVW bounds {lo / size} + {w / size} do not lie on the atlas's texels")
    return image[p[2] : p[2] + n[2], p[1] : p[1] + n[1], p[0] : p[0] + n[0]].reshape(-1, image.shape[3])


def volume_values(
    resolution: Iterable[SupportsInt], entry: tuple[np.ndarray, np.ndarray], blur: bool | None = None
) -> dict[str, tuple[Sdf.ValueTypeName, object]]:
    """attribute -> (Sdf type, value) of a volume's mask outputs, for writeback.author_volume;
    blur (when given): whether the atlas copy went through shadowmask.blur (`usdlightvol pack`
    re-applies it)."""
    T = Sdf.ValueTypeNames
    out: dict[str, tuple[Sdf.ValueTypeName, object]] = {
        SHADOW_RESOLUTION: (T.Int3, tuple(int(r) for r in resolution)),
        SHADOW_UVW_MIN: (T.Float3, tuple(float(v) for v in entry[0])),
        SHADOW_UVW_SCALE: (T.Float3, tuple(float(v) for v in entry[1])),
    }
    if blur is not None:
        out[SHADOW_BLUR] = (T.Bool, bool(blur))
    return out


def clear(layer: Sdf.Layer, prim_path: str) -> None:
    """Remove a volume's mask outputs from layer (a volume no shadowed light reaches now)."""
    spec = layer.GetPrimAtPath(prim_path)
    if spec:
        for name in OUTPUTS:
            if name in spec.attributes:
                spec.RemoveProperty(spec.attributes[name])


def uvw(prim: Usd.Prim) -> tuple[np.ndarray, np.ndarray] | None:
    """(shadowUvwMin, shadowUvwScale) authored on a baked volume, or None (no mask)."""
    lo, sc = prim.GetAttribute(SHADOW_UVW_MIN), prim.GetAttribute(SHADOW_UVW_SCALE)
    if not (lo and sc and lo.HasAuthoredValue() and sc.HasAuthoredValue()):
        return None
    a, b = np.array(lo.Get(), np.float64), np.array(sc.Get(), np.float64)
    if a.shape != (3,) or b.shape != (3,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise BakeError(
            f"{prim.GetPath()}: {SHADOW_UVW_MIN} / {SHADOW_UVW_SCALE} must be finite float3 values (re-bake the stage)"
        )
    return a, b


def sample(prim: Usd.Prim, image: np.ndarray, rel: np.ndarray, trilinear) -> np.ndarray:
    """(N, 4) mask channels of a baked volume at points rel = saturate(local + 0.5) (N, 3),
    read from the atlas image with trilinear(image, uvw); ones when it has no mask.  A blend of
    volumes weights these as it weights the SH."""
    entry = uvw(prim)
    if entry is None:
        return np.ones((len(rel), SLOTS))
    return np.clip(trilinear(image, entry[0] + rel * entry[1]), 0.0, 1.0)


def blur(values: np.ndarray, resolution) -> np.ndarray:
    """(N, C) flat x-fastest values through the separable 3x3x3 [1, 2, 1] / 4 filter, edge
    voxels repeated (keeps [0, 1] and constants)."""
    rx, ry, rz = resolution
    a = np.asarray(values, np.float64).reshape(rz, ry, rx, -1)
    for axis in range(3):
        p = np.pad(a, [(1, 1) if i == axis else (0, 0) for i in range(4)], mode="edge")
        lo = np.take(p, np.arange(0, a.shape[axis]), axis=axis)
        mid = np.take(p, np.arange(1, a.shape[axis] + 1), axis=axis)
        hi = np.take(p, np.arange(2, a.shape[axis] + 2), axis=axis)
        a = 0.25 * lo + 0.5 * mid + 0.25 * hi
    return a.reshape(values.shape)
