"""Sampling routines (vectorised): maps from [0,1)^2 to directions and points, with pdfs.

All directions are unit float64 vectors; pdfs are per steradian (or per unit area for areas).
Every routine has a chi-square test in tests/test_sampling.py.
"""
from __future__ import annotations

import numpy as np
from scipy.stats import qmc

FOUR_PI = 4.0 * np.pi


def uniform_sphere(u: np.ndarray) -> np.ndarray:
    """Uniform directions on the unit sphere; pdf = 1 / (4 pi)."""
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def concentric_disk(u: np.ndarray) -> np.ndarray:
    """Uniform points on the unit disk (Shirley-Chiu concentric map), shape (N, 2)."""
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(first, (np.pi / 4) * (b / a), (np.pi / 2) - (np.pi / 4) * (a / b))
    theta = np.where((a == 0) & (b == 0), 0.0, theta)
    return np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t, b) with (t, b, n) right-handed, branchless (Duff et al. 2017)."""
    sign = np.where(n[:, 2] >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    t = np.stack([1.0 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], axis=1)
    bt = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], axis=1)
    return t, bt


def to_world(local: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Local (x, y, z) about normal n (z axis) -> world."""
    t, b = orthonormal_basis(n)
    return local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * n


def cosine_hemisphere(u: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Cosine-weighted directions about unit normals n; pdf = cos(theta) / pi."""
    d = concentric_disk(u)
    z = np.sqrt(np.maximum(0.0, 1.0 - (d * d).sum(axis=1)))
    return to_world(np.column_stack([d, z]), n)


def uniform_cone(u: np.ndarray, axis: np.ndarray, cos_max: np.ndarray | float) -> np.ndarray:
    """Uniform directions within angle acos(cos_max) of unit axes; pdf = 1 / (2 pi (1 - cos_max))."""
    cos_t = 1.0 - u[:, 0] * (1.0 - cos_max)
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * np.pi * u[:, 1]
    return to_world(np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), cos_t], axis=1), axis)


def sobol_table(n: int, dims: int, seed: int) -> np.ndarray:
    """n scrambled Sobol points in [0,1)^dims (n rounded up to a power of two, then cut)."""
    m = max(0, int(np.ceil(np.log2(max(n, 1)))))
    pts = qmc.Sobol(d=dims, scramble=True, seed=seed).random_base2(m)
    return pts[:n]


def shifted(table: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Cranley-Patterson rotation: table (S, D) shifted by one random offset per group (G, D)
    -> (G * S, D).  Each group's estimate stays unbiased and groups are independent."""
    out = table[None, :, :] + shifts[:, None, :]
    out -= np.floor(out)
    return out.reshape(-1, table.shape[1])
