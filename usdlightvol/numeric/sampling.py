"""Sampling routines (vectorised): maps from [0,1)^2 to directions and points, with pdfs.

All directions are unit float64 vectors; pdfs are per steradian (or per unit area for areas).
Every routine has a chi-square test in tests/numeric/test_sampling.py.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

from usdlightvol.numeric import kernels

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


def power_heuristic(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """MIS weight of technique a against b (power heuristic, beta 2), both pdfs in the same
    measure: pa^2 / (pa^2 + pb^2).  pa = inf (a delta technique) gives 1; pa = 0 gives 0."""
    pa = np.asarray(pa, np.float64)
    pb = np.asarray(pb, np.float64)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        r = np.where(pa > 0, np.where(np.isinf(pa), 0.0, pb / np.where(pa > 0, pa, 1.0)), np.inf)
        return np.where(pa > 0, 1.0 / (1.0 + r * r), 0.0)


def closed_cdf(pmf: np.ndarray) -> np.ndarray:
    """(..., n + 1) cdf of pmfs (..., n) over their last axis: 0 first, and exactly 1 from the end
    of the last positive bin on (so zero-probability bins at the end have zero width however the
    sum rounds; a row of zeros ends at 1 too)."""
    pmf = np.asarray(pmf, np.float64)
    n = pmf.shape[-1]
    cdf = np.concatenate([np.zeros(pmf.shape[:-1] + (1,)), np.cumsum(pmf, axis=-1)], axis=-1)
    if n == 0:
        cdf[..., -1] = 1.0
        return cdf
    pos = pmf > 0
    last = np.where(pos.any(axis=-1), n - 1 - np.argmax(pos[..., ::-1], axis=-1), n - 1)
    cdf[np.arange(n + 1) > np.asarray(last)[..., None]] = 1.0
    return cdf


class Distribution1D:
    """Piecewise-constant distribution over n equal bins of [0, 1) with weights w >= 0.
    sample(u) -> (bin, pmf of the bin, u remapped to [0, 1) within the bin)."""

    def __init__(self, weights: np.ndarray):
        w = np.clip(np.nan_to_num(np.asarray(weights, np.float64)), 0.0, None)
        self.total = float(w.sum())
        self.pmf = w / self.total if self.total > 0 else np.full(len(w), 1.0 / max(len(w), 1))
        self.cdf = closed_cdf(self.pmf)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the last bin whose cdf <= u: zero-probability bins (zero width) are never chosen
        u = np.clip(u, 0.0, np.nextafter(1.0, 0.0))
        i = np.clip(np.searchsorted(self.cdf, u, side="right") - 1, 0, len(self.pmf) - 1)
        p = self.pmf[i]
        rem = np.clip((u - self.cdf[i]) / p, 0.0, np.nextafter(1.0, 0.0))
        return i, p, rem


class Distribution2D:
    """Piecewise-constant distribution over an (H, W) grid of weights on [0,1)^2 (row y,
    column x; x = u, y = v): a marginal over rows and a conditional per row.
    sample(u) -> (x, y) in [0,1)^2 and the density per unit (u, v) area; pdf(x, y) the same."""

    def __init__(self, weights: np.ndarray):
        w = np.clip(np.nan_to_num(np.asarray(weights, np.float64)), 0.0, None)
        self.h, self.w = w.shape
        rows = w.sum(axis=1)
        self.marginal = Distribution1D(rows)
        safe = np.where(rows > 0, rows, 1.0)[:, None]
        cond = np.where(rows[:, None] > 0, w / safe, 1.0 / self.w)
        self.cond_cdf = closed_cdf(cond)
        self.cond_pmf = cond
        total = w.sum()
        self.density = w / total * (self.h * self.w) if total > 0 else np.ones_like(w)

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Invert the marginal's cdf for v, then the chosen row's for u (kernels.sample_2d)."""
        m = self.marginal
        return kernels.sample_2d(
            m.cdf, m.pmf, self.cond_cdf, self.cond_pmf, self.density, np.ascontiguousarray(u, np.float64)
        )

    def pdf(self, xy: np.ndarray) -> np.ndarray:
        x = np.clip((xy[:, 0] * self.w).astype(np.int64), 0, self.w - 1)
        y = np.clip((xy[:, 1] * self.h).astype(np.int64), 0, self.h - 1)
        return self.density[y, x]
