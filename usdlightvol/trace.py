"""Batched ray queries through Embree (embreex): closest hits and shadow tests.

Geometry is given in the bake frame (float64, already shifted near the origin) and handed to
Embree as float32.  Embree has no tnear, so callers offset origins with `offset_origin`, whose
size scales with the coordinates' magnitude.  embreex releases the GIL, so calls from several
threads run in parallel.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex import mesh_construction

FAR = np.float32(1e30)


@dataclass
class Hits:
    hit: np.ndarray    # (N,) bool
    prim: np.ndarray   # (N,) triangle index (-1 on a miss)
    t: np.ndarray      # (N,) float64 distance


class Tracer:
    """Counts every ray it traces (`rays`), thread-safely."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray):
        self.empty = len(triangles) == 0
        self._lock = threading.Lock()
        self.rays = 0
        if not self.empty:
            self._scene = rtcore_scene.EmbreeScene()
            self._mesh = mesh_construction.TriangleMesh(
                self._scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(triangles, np.int32))
        # float32 rounding of the largest coordinate bounds the self-intersection distance
        mag = float(np.abs(vertices).max()) if len(vertices) else 1.0
        self.epsilon = max(mag, 1.0) * 2.0 ** -17

    def _count(self, n: int) -> None:
        with self._lock:
            self.rays += n

    def closest(self, o: np.ndarray, d: np.ndarray) -> Hits:
        n = len(o)
        self._count(n)
        if self.empty or n == 0:
            return Hits(np.zeros(n, bool), np.full(n, -1, np.int64), np.full(n, np.inf))
        res = self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), output=True)
        prim = res["primID"].astype(np.int64)
        hit = prim >= 0
        t = np.where(hit, res["tfar"].astype(np.float64), np.inf)
        return Hits(hit, prim, t)

    def occluded(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """(N,) bool: something lies along o + t d for 0 < t < tmax."""
        n = len(o)
        self._count(n)
        if self.empty or n == 0:
            return np.zeros(n, bool)
        dist = np.where(np.isfinite(tmax), tmax, FAR).astype(np.float32)
        res = self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32),
                              dists=dist, query="OCCLUDED")
        return np.asarray(res) >= 0


def offset_along(p: np.ndarray, n: np.ndarray, eps: float) -> np.ndarray:
    """Move surface points p along unit normals n by eps plus a term proportional to |p|
    (float32 rounding grows with magnitude)."""
    return p + n * (eps + np.abs(p).max(axis=1) * 2.0 ** -20)[:, None]


def offset_origin(p: np.ndarray, n: np.ndarray, d: np.ndarray, eps: float) -> np.ndarray:
    """offset_along, to the side of n that direction d leaves from."""
    side = np.where(np.einsum("ij,ij->i", n, d) >= 0, 1.0, -1.0)
    return offset_along(p, n * side[:, None], eps)
