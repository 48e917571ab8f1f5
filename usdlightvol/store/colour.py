"""Pack-time colour correction of a volume's SH, hue preserved (the VDB stays raw).

Each vector v keeps its direction (so L0's hue and each channel's L1 direction are kept):
L0 as one RGB vector per voxel, and each colour channel's L1 vector per voxel, gets

    |v|  ->  |v| * 2^(exposure + shadows (1 - w) + highlights w),   w = |v| / (|v| + m)

with m the volume's mean |L0| (over voxels): shadows act fully at 0 and half at m,
highlights not at 0, half at m and fully far above it.  Exposure, shadows and highlights are
in stops (lightVolume:exposure, :shadows, :highlights; all 0 leaves the data unchanged).
"""

from __future__ import annotations

import numpy as np


def _gain(mag: np.ndarray, mean: float, exposure: float, shadows: float, highlights: float) -> np.ndarray:
    w = mag / np.maximum(mag + mean, 1e-300)
    return np.exp2(exposure + shadows * (1.0 - w) + highlights * w)


def correct(
    L0: np.ndarray, L1: np.ndarray, exposure: float = 0.0, shadows: float = 0.0, highlights: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) colour-corrected as in the module docstring (new arrays)."""
    L0 = np.asarray(L0, np.float64)
    L1 = np.asarray(L1, np.float64)
    if exposure == 0.0 and shadows == 0.0 and highlights == 0.0:
        return L0.copy(), L1.copy()
    m0 = np.linalg.norm(L0, axis=-1)
    mean = float(m0.mean()) if m0.size else 0.0
    g0 = _gain(m0, mean, exposure, shadows, highlights)
    g1 = _gain(np.linalg.norm(L1, axis=-1), mean, exposure, shadows, highlights)
    return L0 * g0[..., None], L1 * g1[..., None]
