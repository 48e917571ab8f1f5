"""Probes inside geometry: detection by back-face hits, and filling from valid neighbours.

A probe whose direction samples hit back faces of single-sided geometry in at least
INVALID_BACKFACE_FRACTION of cases is inside a closed object (the reference system uses the
same 0.1; Unreal 0.3, DDGI 0.25).  Invalid probes take the mean of the valid probes among their
3x3x3 neighbours, repeated (each pass lets values spread one voxel further) until every
probe has a value or FILL_PASSES passes are done; probes with no valid probe in reach get 0.
"""
from __future__ import annotations

import numpy as np

INVALID_BACKFACE_FRACTION = 0.1
FILL_PASSES = 8


def invalid_mask(backface_fraction: np.ndarray) -> np.ndarray:
    return backface_fraction >= INVALID_BACKFACE_FRACTION


def fill_invalid(values: np.ndarray, valid: np.ndarray, resolution: tuple[int, int, int]) -> np.ndarray:
    """values: (N, C) in flat voxel order (x fastest); valid: (N,) bool.  Returns filled values."""
    rx, ry, rz = resolution
    grid = values.reshape(rz, ry, rx, -1).astype(np.float64).copy()
    ok = valid.reshape(rz, ry, rx).copy()
    grid[~ok] = 0.0
    for _ in range(FILL_PASSES):
        if ok.all():
            break
        total = np.zeros_like(grid)
        count = np.zeros(ok.shape)
        g = np.pad(grid * ok[..., None], ((1, 1), (1, 1), (1, 1), (0, 0)))
        c = np.pad(ok.astype(np.float64), 1)
        for dz in range(3):
            for dy in range(3):
                for dx in range(3):
                    total += g[dz:dz + rz, dy:dy + ry, dx:dx + rx]
                    count += c[dz:dz + rz, dy:dy + ry, dx:dx + rx]
        fill = ~ok & (count > 0)
        grid[fill] = total[fill] / count[fill][:, None]
        ok = ok | fill
    return grid.reshape(values.shape)
