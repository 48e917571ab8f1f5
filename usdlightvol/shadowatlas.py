"""Shadow masks in the atlas, their UVW transform on the volume, and their run-time lookup.

Each volume's mask (shadowmask.VolumeMask, channel s = the light of shadow slot s) is one more
RGBA half-float island of the stage's atlas, with one voxel of edge padding like the SH
islands: `add_islands` packs the SH atlas (one block, its islands unchanged) and the mask
islands with atlas.pack and rebases the SH islands' UVW bounds into the larger atlas.  Bounds
lie on texel faces as for the SH textures: island at padded corner p, size w, atlas size W:
shadowUvwMin = (p + 1) / W, shadowUvwScale = w / W, so mask voxel centres are texel centres.

Run time (evaluate): uvw = shadowUvwMin + saturate(local + 0.5) * shadowUvwScale, sampled
trilinearly; a shadowed light's factor is the channel of its slot; outside every volume, in a
volume without a mask, and for lights without a slot the factor is 1.
"""
from __future__ import annotations

import hashlib

import numpy as np
from pxr import Sdf, Usd

from . import atlas as atlas_io
from .errors import BakeError
from .pointlights import PackedLight
from .slots import SLOTS

SHADOW_RESOLUTION = "lightVolume:shadows:resolution"
SHADOW_UVW_MIN = "lightVolume:atlas:shadowUvwMin"
SHADOW_UVW_SCALE = "lightVolume:atlas:shadowUvwScale"
OUTPUTS = (SHADOW_RESOLUTION, SHADOW_UVW_MIN, SHADOW_UVW_SCALE)


def add_islands(atlas: atlas_io.Atlas, masks: list[tuple[tuple[int, int, int], np.ndarray]]
                ) -> tuple[atlas_io.Atlas, list[tuple[np.ndarray, np.ndarray]]]:
    """(the atlas with the mask islands added, (uvwMin, uvwScale) per mask).

    masks: (resolution (x, y, z), values (N, 4) in [0, 1], flat x-fastest).  Identical
    islands are stored once.  The SH entries of the returned atlas point at the same texels."""
    if not masks:
        return atlas, []
    D, H, W, _ = atlas.image.shape
    islands: list[np.ndarray] = []
    index: dict[bytes, int] = {}
    refs = []
    for res, values in masks:
        rx, ry, rz = res
        half = np.clip(np.nan_to_num(np.asarray(values, np.float64), nan=1.0), 0.0, 1.0).astype(np.float16)
        grid = np.pad(half.reshape(rz, ry, rx, SLOTS), ((1, 1), (1, 1), (1, 1), (0, 0)), mode="edge")
        key = hashlib.sha1(grid.tobytes() + str(grid.shape).encode()).digest()
        if key not in index:
            index[key] = len(islands)
            islands.append(grid)
        refs.append(index[key])
    sizes = [np.array([W, H, D])] + [np.array([g.shape[2], g.shape[1], g.shape[0]]) for g in islands]
    positions, extent = atlas_io.pack(sizes)
    nW, nH, nD = (int(e) for e in extent)
    image = np.zeros((nD, nH, nW, 4), np.float32)
    x, y, z = (int(v) for v in positions[0])
    image[z:z + D, y:y + H, x:x + W] = atlas.image
    for g, p in zip(islands, positions[1:]):
        x, y, z = (int(v) for v in p)
        image[z:z + g.shape[0], y:y + g.shape[1], x:x + g.shape[2]] = g.astype(np.float32)
    old, new = np.array([W, H, D], np.float64), extent.astype(np.float64)
    base = np.asarray(positions[0], np.float64)
    entries = [[((lo * old + base) / new, sc * old / new) for lo, sc in vol] for vol in atlas.entries]
    mask_entries = [((positions[1 + r] + 1) / new, np.array(res, np.float64) / new)
                    for (res, _), r in zip(masks, refs)]
    island_voxels = atlas.island_voxels + sum(int(np.prod(g.shape[:3])) for g in islands)
    return atlas_io.Atlas(image, entries, list(atlas.clamped), island_voxels, atlas.dering), mask_entries


def volume_values(resolution, entry) -> dict:
    """attribute -> (Sdf type, value) of a volume's mask outputs, for writeback.author_volume."""
    T = Sdf.ValueTypeNames
    return {SHADOW_RESOLUTION: (T.Int3, tuple(int(r) for r in resolution)),
            SHADOW_UVW_MIN: (T.Float3, tuple(float(v) for v in entry[0])),
            SHADOW_UVW_SCALE: (T.Float3, tuple(float(v) for v in entry[1]))}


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
        raise BakeError(f"{prim.GetPath()}: {SHADOW_UVW_MIN} / {SHADOW_UVW_SCALE} must be finite float3 values "
                        "(re-bake the stage)")
    return a, b


def sample(prim: Usd.Prim, image: np.ndarray, rel: np.ndarray, trilinear) -> np.ndarray:
    """(N, 4) mask channels of a baked volume at points rel = saturate(local + 0.5) (N, 3),
    read from the atlas image with trilinear(image, uvw); ones when it has no mask.  A blend of
    volumes weights these as it weights the SH."""
    entry = uvw(prim)
    if entry is None:
        return np.ones((len(rel), SLOTS))
    return np.clip(trilinear(image, entry[0] + rel * entry[1]), 0.0, 1.0)


def light_factors(lights: list[PackedLight], slot_masks: np.ndarray) -> np.ndarray | None:
    """(N, M) shadow factor of each light at each point from the sampled mask channels
    slot_masks (N, 4) (1 where no mask); None when no light has a slot."""
    slots = np.array([lt.shadow_slot for lt in lights], np.int64)
    if not np.any(slots >= 0):
        return None
    out = np.ones((len(slot_masks), len(lights)))
    on = np.nonzero(slots >= 0)[0]
    out[:, on] = np.clip(slot_masks[:, slots[on]], 0.0, 1.0)
    return out
