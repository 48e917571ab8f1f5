"""Many lights: pick one light per vertex with a spatially varying probability.

`LightSet` batches the one light interface (lights.Light) over a list of lights: each point
brings its own light index.  Sphere and point lights without shaping are evaluated together
as arrays (a thousand lamps cost what one does); other lights one by one over the indices
that name them.

`LightSampler` is a light-cut-like spatial sampler in the spirit of pbrt-v4's BVHLightSampler:
the scene's bounds are cut into a grid of at most MAX_CELLS cells, and in each cell a light's
pick probability is proportional to `Light.irradiance_bound` at the cell (flux over squared
distance, floored by the cell's and the light's size; 0 only for a one-sided emitter that faces
away from the whole cell; infinite lights by their irradiance).  `sample(p, u)` returns the
index and its probability (pmf; 0 when no light is to be sampled there); `pmf(p, index)` the
probability of a given index, so MIS and the estimator divide by the probability actually
used.  Lights with `light_sampled` False (a constant dome) get probability 0 everywhere.  Points outside the grid use the
nearest cell after a power-only fallback row guarantees every light a non-zero probability
there (`pmf` agrees).
"""
from __future__ import annotations

import numpy as np

from .lights import Light, LightSample, PointLight, SphereLight, point_geometry, sphere_hit, sphere_pdf, sphere_sample

MAX_CELLS = 512


class LightSet:
    """Vectorised sample / pdf / hit over per-point light indices."""

    def __init__(self, lights: list[Light]):
        self.lights = list(lights)
        n = len(self.lights)
        self.delta = np.array([bool(light.delta) for light in self.lights], bool)
        self.hittable = np.array([bool(light.hittable) for light in self.lights], bool)
        self.radiance = np.array([light.radiance for light in self.lights], np.float64).reshape(n, 3)
        self.centre = np.zeros((n, 3))
        self.size = np.zeros(n)
        self.pack = np.zeros(n, np.int8)            # 1: plain sphere, 2: plain point, 0: one by one
        for i, light in enumerate(self.lights):
            if type(light) is SphereLight and light.shaping is None:
                self.pack[i], self.centre[i], self.size[i] = 1, light.centre, light.radius
            elif type(light) is PointLight and light.shaping is None:
                self.pack[i], self.centre[i], self.size[i] = 2, light.position, light.min_distance

    def __len__(self) -> int:
        return len(self.lights)

    def _groups(self, idx: np.ndarray):
        """(kind, rows, light index or None) groups of the points."""
        kinds = self.pack[idx]
        for k in (1, 2):
            rows = np.nonzero(kinds == k)[0]
            if len(rows):
                yield k, rows, None
        rows0 = np.nonzero(kinds == 0)[0]
        if len(rows0):
            order = rows0[np.argsort(idx[rows0], kind="stable")]
            ids, starts = np.unique(idx[order], return_index=True)
            for j, (li, s) in enumerate(zip(ids, starts)):
                e = starts[j + 1] if j + 1 < len(starts) else len(order)
                yield 0, order[s:e], int(li)

    def sample(self, idx: np.ndarray, p: np.ndarray, u: np.ndarray) -> LightSample:
        n = len(p)
        out = LightSample(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), np.zeros(n))
        for kind, rows, li in self._groups(idx):
            li_rows = idx[rows]
            if kind == 1:
                wi, dist, solid = sphere_sample(p[rows], u[rows], self.centre[li_rows], self.size[li_rows])
                with np.errstate(divide="ignore"):
                    pdf = np.where(solid > 0, 1.0 / np.where(solid > 0, solid, 1.0), 0.0)
                value = self.radiance[li_rows] * solid[:, None]
            elif kind == 2:
                wi, dist, inv_r2 = point_geometry(p[rows], self.centre[li_rows], self.size[li_rows])
                value, pdf = self.radiance[li_rows] * inv_r2[:, None], np.full(len(rows), np.inf)
            else:
                s = self.lights[li].sample(p[rows], u[rows])
                wi, dist, value, pdf = s.wi, s.dist, s.value, s.pdf
            out.wi[rows], out.dist[rows], out.value[rows], out.pdf[rows] = wi, dist, value, pdf
        return out

    def pdf(self, idx: np.ndarray, p: np.ndarray, wi: np.ndarray) -> np.ndarray:
        """(N,) solid-angle pdf of light idx's sampling from p toward wi (emitters: see pdf_hit)."""
        out = np.zeros(len(p))
        for kind, rows, li in self._groups(idx):
            if kind == 1:
                out[rows] = sphere_pdf(p[rows], wi[rows], self.centre[idx[rows]], self.size[idx[rows]])
            elif kind == 2:
                out[rows] = np.inf
            else:
                out[rows] = self.lights[li].pdf(p[rows], wi[rows])
        return out

    def hit(self, idx: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, radiance) of rays against light idx (each ray its own light)."""
        t = np.full(len(o), np.inf)
        rad = np.zeros((len(o), 3))
        for kind, rows, li in self._groups(idx):
            if kind == 1:
                tt = sphere_hit(o[rows], d[rows], self.centre[idx[rows]], self.size[idx[rows]])
                t[rows], rad[rows] = tt, np.where(np.isfinite(tt)[:, None], self.radiance[idx[rows]], 0.0)
            elif kind == 0:
                t[rows], rad[rows] = self.lights[li].hit(o[rows], d[rows])
        return t, rad


class LightSampler:
    """Spatial pick probabilities over a grid of cells spanning [lo, hi] (see module doc)."""

    def __init__(self, lights: list[Light], lo: np.ndarray, hi: np.ndarray, max_cells: int = MAX_CELLS):
        self.n = len(lights)
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        ext = np.maximum(hi - lo, 1e-6 * max(float(np.max(hi - lo)), 1e-6))
        pad = 1e-3 * ext
        self.lo, self.hi = lo - pad, hi + pad
        ext = self.hi - self.lo
        k = (max_cells / np.prod(ext / ext.max())) ** (1.0 / 3.0)
        self.res = np.maximum(1, np.floor(ext / ext.max() * k)).astype(np.int64)
        while np.prod(self.res) > max_cells:
            self.res[np.argmax(self.res)] -= 1
        self.cell = ext / self.res
        g = np.stack(np.meshgrid(*[np.arange(r) for r in self.res], indexing="ij"), axis=-1).reshape(-1, 3)
        centres = self.lo + (g + 0.5) * self.cell
        half = np.full(len(centres), 0.5 * float(np.linalg.norm(self.cell)))
        power = np.array([max(float(np.sum(light.power())), 0.0) if not light.infinite else 0.0 for light in lights])
        use = np.array([bool(light.light_sampled) for light in lights], bool)
        if self.n:
            imp = np.stack([np.clip(np.nan_to_num(light.irradiance_bound(centres, half)), 0.0, None)
                            for light in lights], axis=1)
            # fallback row (outside the grid): irradiance at the grid's scale, never zero
            far = np.array([float(np.mean(light.irradiance_bound(centres, half * 0 + float(np.linalg.norm(ext)))))
                            for light in lights])
            far = np.where(far > 0, far, np.where(power > 0, power, 1.0) * 1e-12)
            imp = np.concatenate([imp, far[None, :]]) * use[None, :]
        else:
            imp = np.zeros((len(centres) + 1, 0))
        tot = imp.sum(axis=1, keepdims=True)
        self.table = np.where(tot > 0, imp / np.where(tot > 0, tot, 1.0), 0.0)   # all 0: nothing to sample
        cdf = np.concatenate([np.zeros((len(self.table), 1)), np.cumsum(self.table, axis=1)], axis=1)
        cdf[:, -1] = 1.0
        self._cdf = cdf
        self._single = float(self.n == 1 and use[0])          # one light: always it (when sampled)
        self._flat = (cdf + 2.0 * np.arange(len(cdf))[:, None]).ravel()

    def cells(self, p: np.ndarray) -> np.ndarray:
        """(N,) row of each point's cell (the last row for points outside the grid)."""
        ijk = np.floor((p - self.lo) / self.cell).astype(np.int64)
        outside = np.any((ijk < 0) | (ijk >= self.res), axis=1)
        ijk = np.clip(ijk, 0, self.res - 1)
        row = (ijk[:, 0] * self.res[1] + ijk[:, 1]) * self.res[2] + ijk[:, 2]
        return np.where(outside, len(self.table) - 1, row)

    def sample(self, p: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(light index (N,), its pick probability (N,)) for points p and numbers u in [0, 1)."""
        if self.n == 1:
            return np.zeros(len(p), np.int64), np.full(len(p), self._single)
        row = self.cells(p)
        uu = np.clip(u, 0.0, np.nextafter(1.0, 0.0))
        pos = np.searchsorted(self._flat, uu + 2.0 * row, side="right") - 1
        idx = np.clip(pos - row * (self.n + 1), 0, self.n - 1)
        return idx, self.table[row, idx]

    def pmf(self, p: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """(N,) pick probability of light idx at points p."""
        if self.n == 1:
            return np.full(len(p), self._single)
        return self.table[self.cells(p), idx]
