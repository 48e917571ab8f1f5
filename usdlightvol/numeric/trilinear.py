"""The trilinear read a GPU's texture filter makes: what every runtime reads from the atlas."""

from __future__ import annotations

import numpy as np


def sample_trilinear(image: np.ndarray, uvw: np.ndarray) -> np.ndarray:
    """image (D, H, W, C), uvw (N, 3) normalised -> (N, C), clamped at the atlas border."""
    D, H, W, _ = image.shape
    size = np.array([W, H, D], np.float64)
    t = uvw * size - 0.5
    i0 = np.floor(t)
    f = t - i0
    i0 = i0.astype(np.int64)
    out = np.zeros((len(uvw), image.shape[3]))
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                ix = np.clip(i0[:, 0] + dx, 0, W - 1)
                iy = np.clip(i0[:, 1] + dy, 0, H - 1)
                iz = np.clip(i0[:, 2] + dz, 0, D - 1)
                w = (
                    (f[:, 0] if dx else 1 - f[:, 0])
                    * (f[:, 1] if dy else 1 - f[:, 1])
                    * (f[:, 2] if dz else 1 - f[:, 2])
                )
                out += w[:, None] * image[iz, iy, ix]
    return out
