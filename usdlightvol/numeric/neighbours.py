"""Sums over the 3x3x3 neighbourhood of every voxel of a grid (flat values, x fastest)."""

from __future__ import annotations

import numpy as np


def box_sum(values: np.ndarray, resolution: tuple[int, int, int]) -> np.ndarray:
    """values: (N, ...) in flat voxel order (x fastest) of `resolution` (rx, ry, rz).  Returns
    the same shape: per voxel the sum over itself and its up to 26 neighbours inside the grid."""
    rx, ry, rz = (int(r) for r in resolution)
    tail = values.shape[1:]
    g = np.pad(
        np.asarray(values, np.float64).reshape((rz, ry, rx) + tail), ((1, 1), (1, 1), (1, 1)) + ((0, 0),) * len(tail)
    )
    out = np.zeros((rz, ry, rx) + tail)
    for dz in range(3):
        for dy in range(3):
            for dx in range(3):
                out += g[dz : dz + rz, dy : dy + ry, dx : dx + rx]
    return out.reshape(values.shape)
