"""Batched ray queries through Embree (embreex): closest hits and shadow tests.

Geometry is given in the bake frame (float64, already shifted near the volumes) and handed to
Embree as float32.  Embree has no tnear, so callers move ray origins off surfaces with
`offset_along` / `offset_origin` by a bound of the floating-point error at that point (the
idea of pbrt-v4's OffsetRayOrigin), never by the scene's extent:

- `Tracer.closest` re-intersects each hit in float64 with its triangle's float64 plane, so
  o + d t lies on the surface whatever Embree's float32 t was (its error grows with |o| and t).
- What is left is the gap between that plane and the float32 triangle Embree tests the next
  ray against (vertex rounding), the rounding of the new origin to float32 and Embree's own
  arithmetic on v - o.  All are at most 8 float32 ulps of max(|p|, |v_i| - |p|) per hit
  (FLOAT_ERROR = 8 * 2^-24 relative; |v_i| <= |p| + the triangle's diameter D).
- offset_along moves a point by eps + 2 FLOAT_ERROR |p|_inf (twice the |p| part of the bound).
  `Hits.error` is the rest for the triangle hit: 2 FLOAT_ERROR (D - its box distance from the
  origin), 0 for triangles small relative to their distance; pass it as eps for the exact
  local bound.  `Tracer.epsilon`, the scalar fallback, is the largest such per-triangle term,
  so it covers every triangle and is 0-ish when big triangles lie far away (skyboxes).
- `Tracer.occluded` ends each shadow ray short of its end point by the same local bound at
  both ends (2 FLOAT_ERROR (|o| + |end|)), so an emitter's own surface never shadows it.

embreex releases the GIL, so calls from several threads run in parallel.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex import mesh_construction

FAR = np.float32(1e30)
FLOAT_ERROR = 8.0 * 2.0 ** -24      # relative bound of the float32 error of a hit point (see above)
TINY = 1e-30                        # keeps offsets non-zero at the exact origin


@dataclass
class Hits:
    hit: np.ndarray    # (N,) bool
    prim: np.ndarray   # (N,) triangle index (-1 on a miss)
    t: np.ndarray      # (N,) float64 distance (refined in float64 on the triangle's plane)
    error: np.ndarray | None = None   # (N,) the hit triangle's own offset term (0 on a miss), for eps


def local_error(p: np.ndarray) -> np.ndarray:
    """(N,) offset (stage units) covering the float32 error of points p due to their magnitude."""
    return 2.0 * FLOAT_ERROR * np.abs(p).max(axis=1)


class Tracer:
    """Counts every ray it traces (`rays`), thread-safely."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray):
        self.empty = len(triangles) == 0
        self._lock = threading.Lock()
        self.rays = 0
        vertices = np.asarray(vertices, np.float64)
        triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
        if not self.empty:
            self._scene = rtcore_scene.EmbreeScene()
            self._mesh = mesh_construction.TriangleMesh(
                self._scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(triangles, np.int32))
            v = vertices[triangles]
            n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                n = n / np.linalg.norm(n, axis=1, keepdims=True)
            ok = np.all(np.isfinite(n), axis=1)
            self._normal = np.where(ok[:, None], n, 0.0)
            self._plane = np.where(ok, np.einsum("ij,ij->i", self._normal, v[:, 0]), 0.0)   # n . x on the plane
            self._scale = np.abs(v).max(axis=(1, 2))          # for the refinement's tolerance
            self.triangle_error = triangle_error(v)
            self.epsilon = float(max(self.triangle_error.max(), TINY))
        else:
            self.triangle_error = np.zeros(0)
            self.epsilon = TINY

    def _count(self, n: int) -> None:
        with self._lock:
            self.rays += n

    def closest(self, o: np.ndarray, d: np.ndarray) -> Hits:
        n = len(o)
        self._count(n)
        if self.empty or n == 0:
            return Hits(np.zeros(n, bool), np.full(n, -1, np.int64), np.full(n, np.inf), np.zeros(n))
        res = self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), output=True)
        prim = res["primID"].astype(np.int64)
        hit = prim >= 0
        tri = np.where(hit, prim, 0)
        t32 = res["tfar"].astype(np.float64)
        t = np.where(hit, self._refine(o, d, tri, t32), np.inf)
        return Hits(hit, prim, t, np.where(hit, self.triangle_error[tri], 0.0))

    def _refine(self, o, d, tri, t32):
        """float64 distance along each ray to its triangle's plane; Embree's t where that is
        ill-conditioned (grazing) or disagrees beyond Embree's own error."""
        nrm = self._normal[tri]
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            tp = (self._plane[tri] - np.einsum("ij,ij->i", nrm, o)) / np.einsum("ij,ij->i", nrm, d)
            ok = np.abs(tp - t32) <= 1e-3 * (t32 + self._scale[tri]) + 1e-12
        return np.where(ok, tp, t32)

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """(N,) bool: something lies along o + t d for 0 < t < tmax, less the local float
        error bound at both ends (so a surface the segment ends on does not count)."""
        n = len(o)
        self._count(n)
        if self.empty or n == 0:
            return np.zeros(n, bool)
        tmax = np.asarray(tmax, np.float64)
        finite = np.isfinite(tmax)
        # |o| + |end| <= 2 |o| + tmax (max norm, unit d): the bound at both ends
        tm = np.where(finite, tmax, 0.0)
        short = np.where(finite, tm - 2.0 * FLOAT_ERROR * (2.0 * np.abs(o).max(axis=1) + tm), FAR)
        dist = np.maximum(short, 0.0).astype(np.float32)
        res = self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32),
                              dists=dist, query="OCCLUDED")
        return (np.asarray(res) >= 0) & (short > 0)


def triangle_error(v: np.ndarray) -> np.ndarray:
    """(T,) per-triangle offset term for vertices v (T, 3, 3): 2 FLOAT_ERROR times the part of
    the triangle's size that its points' own magnitude does not cover (diameter minus the
    distance, in max norm, from the origin to its bounding box)."""
    if not len(v):
        return np.zeros(0)
    diam = np.abs(v[:, [0, 1, 2]] - v[:, [1, 2, 0]]).max(axis=(1, 2))
    lo, hi = v.min(axis=1), v.max(axis=1)
    gap = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi))).max(axis=1)
    return 2.0 * FLOAT_ERROR * np.maximum(diam - gap, 0.0)


def offset_along(p: np.ndarray, n: np.ndarray, eps) -> np.ndarray:
    """Move surface points p along unit normals n by eps (a scalar, or per point: e.g.
    Hits.error) plus the float error bound of |p| (see the module notes)."""
    return p + n * (eps + local_error(p))[:, None]


def offset_origin(p: np.ndarray, n: np.ndarray, d: np.ndarray, eps) -> np.ndarray:
    """offset_along, to the side of n that direction d leaves from."""
    side = np.where(np.einsum("ij,ij->i", n, d) >= 0, 1.0, -1.0)
    return offset_along(p, n * side[:, None], eps)
