"""Evaluation modes of L1 SH: E(n)/pi from (L0, L1) in the one convention of usdlightvol.

    linear      L0 + dot(L1, n)                          (what the data is fitted for)
    geomerics   the Geomerics non-linear L1 formula: with r = |L1| / (2 L0) (0..1),
                q = (dot(unit(L1), n) + 1) / 2, p = 1 + 2 r, a = (1 - r) / (1 + r):
                L0 (a + (1 - a)(p + 1) q^p).  Exact for uniform light (r = 0) and, facing it,
                for a delta light (r = 1); its mean over normals is L0, as linear's is.
    zh3         hallucinated ZH3 (Roughton et al. 2024): linear plus a zonal L2 band about the
                luminance-weighted L1 axis whose coefficient is guessed from the ratio
                rho = (sqrt(3)/2) |dot(L1_c, axis)| / L0_c (0..sqrt(3)):
                + (sqrt(5)/8) L0_c (0.08 rho + 0.6 rho^2) (3 dot(axis, n)^2 - 1).
                (The paper's radiance-SH form converted to this normalisation: c0 = 2 sqrt(pi) L0,
                c1 = sqrt(3 pi) L1, band-2 cosine factor 1/4, Y20 = sqrt(5/16pi)(3z^2 - 1).)

Arrays: L0 (N, 3), L1 (N, 3 channels, 3 axes), n (N, 3) unit normals -> (N, 3).  Channels
with L0 <= 0 give 0 in the non-linear modes (a non-negative field has L0 >= 0).
"""

from __future__ import annotations

import numpy as np

from usdlightvol.errors import BakeError

MODES = ("linear", "geomerics", "zh3")
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709 weights for the ZH3 axis
_TINY = 1e-30


def check_mode(mode) -> str:
    """mode as one of MODES, else a BakeError naming them."""
    if not isinstance(mode, str) or mode not in MODES:
        raise BakeError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode


def linear(L0: np.ndarray, L1: np.ndarray, n: np.ndarray) -> np.ndarray:
    return L0 + np.einsum("...cj,...j->...c", L1, n)


def geomerics(L0: np.ndarray, L1: np.ndarray, n: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(L1, axis=-1)  # (N, 3)
    pos = L0 > 0
    r = np.where(pos, np.minimum(0.5 * length / np.where(pos, L0, 1.0), 1.0), 0.0)
    cos = np.einsum("...cj,...j->...c", L1, n) / np.maximum(length, _TINY)
    q = np.clip(0.5 * cos + 0.5, 0.0, 1.0)
    p = 1.0 + 2.0 * r
    a = (1.0 - r) / (1.0 + r)
    return np.where(pos, L0 * (a + (1.0 - a) * (p + 1.0) * q**p), 0.0)


def zh3(L0: np.ndarray, L1: np.ndarray, n: np.ndarray) -> np.ndarray:
    lum = np.einsum("c,...cj->...j", LUMINANCE, L1)  # (N, 3)
    axis = lum / np.maximum(np.linalg.norm(lum, axis=-1, keepdims=True), _TINY)
    pos = L0 > 0
    along = np.abs(np.einsum("...cj,...j->...c", L1, axis))
    rho = np.where(pos, (np.sqrt(3.0) / 2.0) * along / np.where(pos, L0, 1.0), 0.0)
    z = np.einsum("...j,...j->...", axis, n)[..., None]
    band2 = (np.sqrt(5.0) / 8.0) * L0 * (0.08 * rho + 0.6 * rho * rho) * (3.0 * z * z - 1.0)
    return linear(L0, L1, n) + np.where(pos, band2, 0.0)


def evaluate(L0: np.ndarray, L1: np.ndarray, n: np.ndarray, mode: str = "linear") -> np.ndarray:
    """E(n)/pi by the named mode (see the module docstring)."""
    return {"linear": linear, "geomerics": geomerics, "zh3": zh3}[check_mode(mode)](L0, L1, n)
