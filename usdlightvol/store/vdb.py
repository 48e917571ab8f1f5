"""One OpenVDB file per volume: Vec3f grids L0, L1r, L1g, L1b, a float grid validity, and
(when known) Vec3f grids stderr (standard error of L0 per channel) and stderrL1 (RMS over the
three axes of the standard error of each channel's L1).  With baked shadows (shadowmask.py):
float grids shadow0..shadow3 (raw visible fraction of the emitter of the light in that shadow
slot, in [0, 1]) and shadowStderr0..3, on the mask's own resolution and index-to-world
transform; metadata shadowLights = "slot: light path" lines.

Values are raw (not deringed) float32.  Every voxel of the box is active (zeros included).
The grid transform maps index (i, j, k) to that voxel's world-space centre.  File metadata:
prim path, convention, samples.  Debian's OpenVDB 10 names the module `pyopenvdb`;
OpenVDB 11+ names it `openvdb`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import pyopenvdb as vdb
except ImportError:  # OpenVDB >= 11
    import openvdb as vdb

from usdlightvol.errors import BakeError
from usdlightvol.usd.volumes import LightVolume

CONVENTION = "E(n)/pi ~= L0 + dot(L1, n); L0 = mean radiance; L1 = (1/2pi) int L w dw; world axes"
GRID_NAMES = ("L0", "L1r", "L1g", "L1b")
_KEEP_ALL = -1.0  # copy tolerance: |v - background| > -1 always, so every voxel stays active


def _to_ijk(flat: np.ndarray, resolution) -> np.ndarray:
    """(N, C) flat x-fastest -> (Rx, Ry, Rz, C) indexed [i, j, k]."""
    rx, ry, rz = resolution
    return np.ascontiguousarray(flat.reshape(rz, ry, rx, -1).transpose(2, 1, 0, 3))


def _from_ijk(arr: np.ndarray) -> np.ndarray:
    return arr.transpose(2, 1, 0, *range(3, arr.ndim)).reshape(-1, *arr.shape[3:])


def _grid(cls, name: str, data: np.ndarray, transform):
    """A grid of background 0 with every voxel of `data` active, zeros included.  (Setting the
    background after the copy instead walks the tree: 0.25 ms a grid, most of a small volume's
    write.)"""
    vec = cls is vdb.Vec3SGrid
    g = cls((0.0, 0.0, 0.0) if vec else 0.0)
    g.copyFromArray(data, (0, 0, 0), (_KEEP_ALL,) * 3 if vec else _KEEP_ALL)
    g.name = name
    g.transform = transform
    return g


def write(
    path: str,
    volume: LightVolume,
    L0: np.ndarray,
    L1: np.ndarray,
    validity: np.ndarray,
    metadata: dict,
    se_L0: np.ndarray | None = None,
    se_L1: np.ndarray | None = None,
    shadow=None,
) -> tuple[tuple[str, int], ...]:
    """L0 (N,3), L1 (N,3,3) [channel, axis], validity (N,), standard errors se_L0 (N,3) and
    se_L1 (N,3,3), all in flat voxel order; shadow: a shadowmask.VolumeMask or None.  Returns
    (grid name, active voxels) in the order written, for reads_back."""
    res = volume.resolution
    xform = vdb.createLinearTransform(volume.index_to_world().tolist())
    grids = [_grid(vdb.Vec3SGrid, "L0", _to_ijk(L0.astype(np.float32), res), xform)]
    for c, name in enumerate(GRID_NAMES[1:]):
        grids.append(_grid(vdb.Vec3SGrid, name, _to_ijk(L1[:, c, :].astype(np.float32), res), xform))
    val = _to_ijk(validity.astype(np.float32)[:, None], res)[..., 0]
    grids.append(_grid(vdb.FloatGrid, "validity", np.ascontiguousarray(val), xform))
    if se_L0 is not None:
        grids.append(_grid(vdb.Vec3SGrid, "stderr", _to_ijk(se_L0.astype(np.float32), res), xform))
    if se_L1 is not None:
        rms = np.sqrt(np.mean(se_L1**2, axis=2)).astype(np.float32)
        grids.append(_grid(vdb.Vec3SGrid, "stderrL1", _to_ijk(rms, res), xform))
    if shadow is not None:
        mres = shadow.resolution
        mxf = vdb.createLinearTransform(shadow.grid.index_to_world().tolist())
        for slot in range(shadow.values.shape[1]):
            if not shadow.lights[slot]:
                continue
            for name, arr in ((f"shadow{slot}", shadow.values), (f"shadowStderr{slot}", shadow.stderr)):
                data = _to_ijk(arr[:, slot : slot + 1].astype(np.float32), mres)[..., 0]
                grids.append(_grid(vdb.FloatGrid, name, np.ascontiguousarray(data), mxf))
        metadata = dict(
            metadata,
            shadowLights="\n".join(f"{s}: {p}" for s, ls in enumerate(shadow.lights) for p in ls),
            shadowResolution=str(tuple(mres)),
        )
    meta = {"primPath": volume.path, "convention": CONVENTION, "resolution": str(tuple(res))}
    meta.update({k: (v if isinstance(v, (str, int, float, bool)) else str(v)) for k, v in metadata.items()})
    vdb.write(path, grids=grids, metadata=meta)
    return tuple((g.name, int(g.activeVoxelCount())) for g in grids)


def reads_back(path: str, written: tuple[tuple[str, int], ...]) -> bool:
    """Whether the file just written holds its last grid whole, with the voxel count written
    (`written`: write's (name, active voxels) pairs).  pyopenvdb does not report short writes,
    and a short file lacks its tail, which holds the last grid; one grid read, not all, as a
    bake of many small volumes reads back each file."""
    name, voxels = written[-1]
    try:
        return int(vdb.read(path, name).activeVoxelCount()) == voxels
    except (RuntimeError, LookupError, ValueError, OSError, TypeError, KeyError):
        return False


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return (text.splitlines()[0] if text else type(e).__name__)[:200]


def read(path: str) -> dict[str, Any]:
    """{'L0': (N,3), 'L1': (N,3,3), 'validity': (N,), 'resolution', 'index_to_world', 'metadata'};
    BakeError naming the file when it is not a whole light-volume .vdb (truncated, another kind)."""
    try:
        grids, meta = vdb.readAll(path)
    except (RuntimeError, LookupError, ValueError, OSError, TypeError) as e:
        raise BakeError(f"{path}: not a readable OpenVDB file (truncated or damaged?): {_first_line(e)}") from None
    by_name = {g.name: g for g in grids}
    missing = [n for n in (*GRID_NAMES, "validity") if n not in by_name]
    if missing:
        raise BakeError(f"{path}: not a usdlightvol .vdb: no grid {', '.join(missing)}")
    lo, hi = by_name["L0"].evalActiveVoxelBoundingBox()
    res = tuple(int(h - l + 1) for l, h in zip(lo, hi))
    out: dict[str, Any] = {"resolution": res, "metadata": dict(meta)}
    for name in GRID_NAMES:
        a = np.zeros(res + (3,), np.float32)
        by_name[name].copyToArray(a, ijk=tuple(lo))
        out[name] = _from_ijk(a)
    v = np.zeros(res, np.float32)
    by_name["validity"].copyToArray(v, ijk=tuple(lo))
    out["validity"] = _from_ijk(v[..., None])[:, 0]
    for name in ("stderr", "stderrL1"):
        if name in by_name:
            a = np.zeros(res + (3,), np.float32)
            by_name[name].copyToArray(a, ijk=tuple(lo))
            out[name] = _from_ijk(a)
    shadows = sorted(n for n in by_name if n.startswith("shadow") and n[6:].isdigit())
    if shadows:  # {slot: (values (M,), stderr (M,))} on the mask's resolution
        lo_m, hi_m = by_name[shadows[0]].evalActiveVoxelBoundingBox()
        mres = tuple(int(h - l + 1) for l, h in zip(lo_m, hi_m))
        out["shadow_resolution"] = mres
        out["shadow"] = {}
        for name in shadows:
            pair = []
            for grid_name in (name, "shadowStderr" + name[6:]):
                a = np.zeros(mres, np.float32)
                by_name[grid_name].copyToArray(a, ijk=tuple(lo_m))
                pair.append(_from_ijk(a[..., None])[:, 0])
            out["shadow"][int(name[6:])] = tuple(pair)
    out["L1"] = np.stack([out["L1r"], out["L1g"], out["L1b"]], axis=1)
    out["grids"] = by_name
    return out
