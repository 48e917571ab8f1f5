"""L1 spherical harmonics in the one convention of usdlightvol.

    E(n) / pi  ~=  L0 + dot(L1, n)               per colour channel
    L0 = (1 / 4pi) * integral L(w) dw            (mean radiance)
    L1 = (1 / 2pi) * integral L(w) w dw          (world-axis 3-vector)

Arrays: L0 has shape (..., 3) (RGB), L1 has shape (..., 3, 3) with L1[..., c, :] the vector of
colour channel c (so L1[..., 0, :] is 'L1r').
"""

from __future__ import annotations

import numpy as np

# Real SH basis constants and cosine-lobe factors, for readers converting to other conventions:
Y00 = 0.282095
Y1 = 0.488603
COSINE_LOBE_0 = np.pi
COSINE_LOBE_1 = 2.0 * np.pi / 3.0
LUMA = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 luminance weights of linear RGB


def evaluate(L0: np.ndarray, L1: np.ndarray, n: np.ndarray) -> np.ndarray:
    """L0 + dot(L1, n) per channel: irradiance / pi for unit normals n (shape (..., 3))."""
    return L0 + np.einsum("...cj,...j->...c", L1, n)


def dering(L0: np.ndarray, L1: np.ndarray) -> np.ndarray:
    """L1 scaled per channel so that L0 + dot(L1, n) >= 0 for all n (as the reference system
    does at pack time): L1 <- normalize(L1) * min(L0, 0.565 |L1|).  Returns new L1."""
    mag = np.linalg.norm(L1, axis=-1)
    new = np.minimum(L0, 0.565 * mag)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(mag > 0, new / mag, 0.0)
    return L1 * scale[..., None]


def sphere_light(L: float, radius: float, distance: float) -> tuple[float, float]:
    """Analytic (L0, |L1|) of an unoccluded sphere of radiance L seen from distance > radius."""
    s = radius / distance
    cos_t = np.sqrt(1.0 - s * s)
    return L * (1.0 - cos_t) / 2.0, L * s * s / 2.0
