"""Batched ray queries through Embree (embreex): closest hits and shadow tests.

Geometry is given in the bake frame (float64, already shifted near the volumes) and handed to
Embree as float32.  Embree has no tnear, so callers move ray origins off surfaces with
`offset_along` / `offset_origin` by a bound of the floating-point error at that point (the
idea of pbrt-v4's OffsetRayOrigin), never by the scene's extent:

- `Tracer.closest` re-intersects each hit in float64 with its triangle's float64 plane, so
  o + d t lies on the surface whatever Embree's float32 t was (its error grows with |o| and t).
- What is left, along the unit normal n of a triangle with vertices v_i, at a point p on it:
  the float32 rounding of the vertices (at most eps32 sum_k |n_k| |v_ik|), of the new origin
  (eps32 |p|_1) and Embree's float32 arithmetic on v - o (a few eps32 times the same two).
  With m = max_i sum_k |n_k| |v_ik| (the triangle's normal-weighted vertex magnitude) that is
  below FLOAT_ERROR (m + |p|_1), FLOAT_ERROR = 8 eps32 = 8 * 2^-24.
- offset_along moves a point by eps + 2 FLOAT_ERROR |p|_1.  `Hits.error` is the rest for the
  triangle hit: 2 FLOAT_ERROR max(0, m - g), g the L1 distance from the origin to the
  triangle's bounding box (so |p|_1 >= g): 0 unless a triangle is big for its distance, as a
  tilted kilometre-wide terrain triangle under the volumes is; an axis-aligned skybox face or a
  tessellated sky dome is not.  Pass it as eps for the exact local bound.  `Tracer.epsilon`,
  the scalar fallback, is the largest per-triangle term, so it covers every triangle.
- `Tracer.occluded` ends each shadow ray short of its end point by the local bound of both
  ends (2 FLOAT_ERROR (2 |o|_1 + 3 tmax) >= 2 FLOAT_ERROR (|o|_1 + |end|_1)), so the surface
  a segment ends on does not shadow it.

Cut-outs and transparency (surface.SurfaceSet, given as `surface`): embreex has no filter
callbacks, so both queries re-trace from just past each hit on a triangle whose material may
let rays through (offset_origin to the far side of its plane) while the surface passes the
ray there (opacity under the cut-out threshold, or a uniform number at least the opacity:
stochastic transmission), at most MAX_LAYERS times, batched over the still-unresolved rays.
The number is a hash of the ray (origin, direction, index in its batch), the triangle, the
layer and the calling thread's salt (`Tracer.salt`: the integrator keys it by seed, volume,
round and chunk, so repeated identical rays, as shadow rays to a delta light from one probe,
get independent numbers in every round), so results are deterministic whatever the
threading.  Scenes without such materials trace as before.

embreex releases the GIL, so calls from several threads run in parallel.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

from usdlightvol.numeric import kernels

FAR = np.float32(1e30)
FLOAT_ERROR = 8.0 * 2.0**-24  # relative bound of the float32 error of a hit point (see above)
TINY = 1e-30  # keeps offsets non-zero at the exact origin
MAX_LAYERS = 64  # cut-out or transparent surfaces one ray passes at most


@dataclass
class Hits:
    hit: np.ndarray  # (N,) bool
    prim: np.ndarray  # (N,) triangle index (-1 on a miss)
    t: np.ndarray  # (N,) float64 distance (refined in float64 on the triangle's plane)
    error: np.ndarray | None = None  # (N,) the hit triangle's own offset term (0 on a miss), for eps
    u: np.ndarray | None = None  # (N,) barycentric of vertex 1: p = (1 - u - v) v0 + u v1 + v v2 (0 on a miss)
    v: np.ndarray | None = None  # (N,) barycentric of vertex 2


def local_error(p: np.ndarray) -> np.ndarray:
    """(N,) offset (stage units) covering the float32 error of points p due to their magnitude."""
    return 2.0 * FLOAT_ERROR * _norm1(p)


def _norm1(p: np.ndarray) -> np.ndarray:
    """(N,) |p|_1 of (N, 3) points (column sums: faster than a reduction over a short axis)."""
    return np.abs(p[:, 0]) + np.abs(p[:, 1]) + np.abs(p[:, 2])


class Tracer:
    """Counts every ray it traces (`rays`), thread-safely."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, surface=None):
        """surface: the scene's surface.SurfaceSet (Scene.surface) for cut-outs and
        transparency; None traces every triangle as opaque."""
        self.empty = len(triangles) == 0
        self.surface = surface if surface is not None and surface.any_clear else None
        self._lock = threading.Lock()
        self._local = threading.local()  # per-thread salt of the pass-through numbers
        self.rays = 0
        vertices = np.asarray(vertices, np.float64)
        triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
        if not self.empty:
            self._scene = rtcore_scene.EmbreeScene()
            self._mesh = mesh_construction.TriangleMesh(
                self._scene, np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(triangles, np.int32)
            )
            # unit normals, plane offsets n . v0, vertex magnitudes (the refinement's tolerance)
            # and offset terms, in one compiled pass (a 1M-triangle scene: 20 ms)
            self._normal, self._plane, self._scale, self.triangle_error = kernels.triangle_frames(
                np.ascontiguousarray(vertices), np.ascontiguousarray(triangles)
            )
            self.epsilon = float(max(self.triangle_error.max(), TINY))
        else:
            self.triangle_error = np.zeros(0)
            self.epsilon = TINY

    def salt(self, *key: int) -> None:
        """Key the pass-through numbers of this thread's following queries by integers (e.g.
        seed, volume, round, chunk); without it they are keyed by the rays alone."""
        h = np.uint64(0)
        with np.errstate(over="ignore"):
            for k in key:
                h = _mix(np.array([h ^ np.uint64(int(k) & 0xFFFFFFFFFFFFFFFF)], np.uint64))[0]
        self._local.salt = h

    def count(self, n: int) -> None:
        """Add n to the rays counted (also rays a forked worker traced with this tracer)."""
        with self._lock:
            self.rays += n

    def closest(self, o: np.ndarray, d: np.ndarray) -> Hits:
        n = len(o)
        self.count(n)
        if self.empty or n == 0:
            z = np.zeros(n)
            return Hits(np.zeros(n, bool), np.full(n, -1, np.int64), np.full(n, np.inf), z, z, z.copy())
        o = np.asarray(o, np.float64)
        d = np.asarray(d, np.float64)
        if self.surface is None:  # one compiled pass over Embree's output
            res = self._scene.run(_f32(o), _f32(d), output=True)
            return Hits(
                *kernels.closest_hits(
                    o,
                    d,
                    res["primID"],
                    res["tfar"],
                    res["u"],
                    res["v"],
                    self._normal,
                    self._plane,
                    self._scale,
                    self.triangle_error,
                )
            )
        # cut-outs and transparency: continue the rays the surface lets through, then refine
        res = self._scene.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), output=True)
        prim = res["primID"].astype(np.int64)
        t32 = res["tfar"].astype(np.float64)
        bu, bv = res["u"].astype(np.float64), res["v"].astype(np.float64)
        self._pass_through(o, d, prim, t32, bu, bv, None)
        hit = prim >= 0
        tri = np.where(hit, prim, 0)
        t = np.where(hit, self._refine(o, d, tri, t32), np.inf)
        return Hits(
            hit, prim, t, np.where(hit, self.triangle_error[tri], 0.0), np.where(hit, bu, 0.0), np.where(hit, bv, 0.0)
        )

    def _pass_through(self, o, d, prim, t, bu, bv, tmax) -> None:
        """Continue rays (in place: prim, t, barycentrics) past hits the surface lets through,
        until they reach a surface that stops them, miss, or pass tmax ((N,) or None); a ray
        still passing after MAX_LAYERS stops at its last hit."""
        surface = self.surface
        assert surface is not None  # called only when the scene has cut-outs
        clear = surface.clear
        todo = np.nonzero((prim >= 0) & clear[np.maximum(prim, 0)])[0]
        for layer in range(MAX_LAYERS):
            if not len(todo):
                return
            tri = prim[todo]
            u = _hash_uniform(o[todo], d[todo], tri, todo, layer, getattr(self._local, "salt", np.uint64(0)))
            ok = surface.passes(tri, bu[todo], bv[todo], u)
            todo, tri = todo[ok], tri[ok]
            if not len(todo):
                return
            tt = self._refine(o[todo], d[todo], tri, t[todo])
            x = o[todo] + d[todo] * tt[:, None]
            o2 = offset_origin(x, self._normal[tri], d[todo], self.triangle_error[tri])
            start = np.einsum("ij,ij->i", o2 - o[todo], d[todo])
            if tmax is None:
                res = self._scene.run(o2.astype(np.float32), np.ascontiguousarray(d[todo], np.float32), output=True)
            else:
                left = np.maximum(tmax[todo] - start, 0.0).astype(np.float32)
                res = self._scene.run(
                    o2.astype(np.float32), np.ascontiguousarray(d[todo], np.float32), dists=left, output=True
                )
            p2 = res["primID"].astype(np.int64)
            hit = p2 >= 0
            prim[todo] = p2
            t[todo] = np.where(hit, start + res["tfar"].astype(np.float64), np.inf)
            bu[todo], bv[todo] = res["u"], res["v"]
            todo = todo[hit & clear[np.maximum(p2, 0)]]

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
        self.count(n)
        if self.empty or n == 0:
            return np.zeros(n, bool)
        # the float32 lengths: tmax less the bound at both ends (|o| + |end| <= 2 |o| + tmax)
        o = np.asarray(o, np.float64)
        d = np.asarray(d, np.float64)
        dist, live = kernels.shadow_lengths(o, np.asarray(tmax, np.float64), float(FAR))
        if self.surface is None:
            res = self._scene.run(_f32(o), _f32(d), dists=dist, query="OCCLUDED")
            return (res >= 0) & live
        res = self._scene.run(
            np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32), dists=dist.copy(), output=True
        )  # embreex writes tfar into dists
        prim = res["primID"].astype(np.int64)
        t = res["tfar"].astype(np.float64)
        bu, bv = res["u"].astype(np.float64), res["v"].astype(np.float64)
        self._pass_through(o, d, prim, t, bu, bv, dist.astype(np.float64))
        return (prim >= 0) & live

    def occluded_rows(self, o: np.ndarray, d: np.ndarray, dist: np.ndarray, idx: np.ndarray, eps: float) -> np.ndarray:
        """occluded(o[idx], d[idx], dist[idx] - eps), with the rows gathered and converted for
        Embree in one compiled pass where that applies."""
        if self.surface is None and not self.empty and len(idx):
            self.count(len(idx))
            o32, d32, length, live = kernels.shadow_rows(
                np.asarray(o, np.float64),
                np.asarray(d, np.float64),
                np.asarray(dist, np.float64),
                idx,
                float(eps),
                float(FAR),
            )
            res = self._scene.run(o32, d32, dists=length, query="OCCLUDED")
            return (res >= 0) & live
        return self.occluded(o[idx], d[idx], dist[idx] - eps)


def _f32(a: np.ndarray) -> np.ndarray:
    """(N, 3) float32 rows for Embree (compiled, GIL released, for C-contiguous float64)."""
    if a.dtype == np.float64 and a.ndim == 2 and a.shape[1] == 3 and a.flags.c_contiguous:
        return kernels.as_float32(a)
    return np.ascontiguousarray(a, np.float32)


_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser (uint64 arithmetic wraps)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def _hash_uniform(
    o: np.ndarray, d: np.ndarray, tri: np.ndarray, index: np.ndarray, layer: int, salt: np.uint64
) -> np.ndarray:
    """(N,) numbers in [0, 1), a hash of each ray's float64 origin and direction bits, its
    triangle, its index in the batch, the layer and a salt: the same whatever the threads."""
    bits = np.ascontiguousarray(np.concatenate([o, d], axis=1), np.float64).view(np.uint64)
    h = np.full(len(o), np.uint64(0x9E3779B97F4A7C15 + layer) ^ salt)
    with np.errstate(over="ignore"):
        for k in range(bits.shape[1]):
            h = _mix(h ^ bits[:, k])
        h = _mix(h ^ tri.astype(np.uint64) ^ (index.astype(np.uint64) << np.uint64(32)))
    return (h >> np.uint64(11)).astype(np.float64) * 2.0**-53


def offset_along(p: np.ndarray, n: np.ndarray, eps) -> np.ndarray:
    """Move surface points p along unit normals n by eps (a scalar, or per point: e.g.
    Hits.error) plus the float error bound of |p| (see the module notes)."""
    return p + n * (eps + local_error(p))[:, None]


def offset_origin(p: np.ndarray, n: np.ndarray, d: np.ndarray, eps) -> np.ndarray:
    """offset_along, to the side of n that direction d leaves from."""
    side = np.where(np.einsum("ij,ij->i", n, d) >= 0, 1.0, -1.0)
    return offset_along(p, n * side[:, None], eps)
