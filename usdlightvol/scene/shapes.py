"""Implicit UsdGeom gprims as polygon meshes in their local space: Sphere, Cube, Cylinder,
Cone, Capsule, Plane (USD's attributes and fallbacks: radius, height, size, width, length,
axis).  Faces are counter-clockwise seen from outside (right-handed).

Curved shapes are surfaces of revolution about their axis with vertices on the true surface,
so the facets lie inside it by at most the chord error (sagitta) `tol` (local units): the
angular step is 2 acos(1 - tol / r), at least MIN_SEGMENTS around and at most MAX_SEGMENTS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom

MIN_SEGMENTS = 12
MAX_SEGMENTS = 1024

TYPES = ("Sphere", "Cube", "Cylinder", "Cone", "Capsule", "Plane")


@dataclass
class PolyMesh:
    points: np.ndarray  # (V, 3) float64, local space
    counts: np.ndarray  # (F,)
    indices: np.ndarray  # (sum counts,)
    capped: bool = False  # the segment count hit MAX_SEGMENTS (chord error above tol)


def segments(radius: float, tol: float, arc: float = 2 * np.pi) -> tuple[int, bool]:
    """Steps over an arc of a circle of `radius` keeping the sagitta <= tol; (n, capped)."""
    if not (radius > 0):
        return 1, False
    x = 1.0 - min(max(tol, 1e-12) / radius, 1.0)
    step = max(2.0 * np.arccos(x), 1e-9)
    full = max(MIN_SEGMENTS, int(np.ceil(2 * np.pi / step)))
    capped = full > MAX_SEGMENTS
    full = min(full, MAX_SEGMENTS)
    return max(1, int(np.ceil(full * arc / (2 * np.pi)))), capped


def _revolve(profile: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Revolve a profile (M, 2) of (radius, z), running from the bottom to the top, about +Z
    with n segments: (points, counts, indices), quads facing away from the axis.  Quads at
    radius-0 points are degenerate (dropped by the collector's degenerate-triangle filter)."""
    m = len(profile)
    phi = 2 * np.pi * np.arange(n) / n
    r, z = profile[:, 0], profile[:, 1]
    pts = np.stack(
        [r[:, None] * np.cos(phi)[None, :], r[:, None] * np.sin(phi)[None, :], np.broadcast_to(z[:, None], (m, n))],
        axis=2,
    ).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(m - 1), np.arange(n), indexing="ij")
    i, j = i.ravel(), j.ravel()
    j1 = (j + 1) % n
    quads = np.stack([i * n + j, i * n + j1, (i + 1) * n + j1, (i + 1) * n + j], axis=1)
    return pts, np.full(len(quads), 4), quads.reshape(-1)


def _arc(cz: float, r: float, a0: float, a1: float, k: int) -> np.ndarray:
    """k + 1 profile points (r sin t, cz - r cos t), t from a0 to a1 (0 = bottom pole)."""
    t = np.linspace(a0, a1, k + 1)
    return np.stack([r * np.sin(t), cz - r * np.cos(t)], axis=1)


def _orient(points: np.ndarray, axis: str) -> np.ndarray:
    """Map shapes built about +Z onto `axis` by a cyclic (handedness-keeping) permutation."""
    if axis == "X":
        return points[:, [2, 0, 1]]
    if axis == "Y":
        return points[:, [1, 2, 0]]
    return points


def _get(prim: Usd.Prim, name: str, time, fallback):
    attr = prim.GetAttribute(name)
    v = attr.Get(time) if attr else None
    return fallback if v is None else v


def tessellate(prim: Usd.Prim, time, tol: float) -> PolyMesh | None:
    """The prim's shape as a PolyMesh (None for another type or a degenerate size)."""
    t = prim.GetTypeName()
    axis = str(_get(prim, "axis", time, "Z"))
    if t == "Cube":
        s = 0.5 * float(_get(prim, "size", time, 2.0))
        if not s > 0:
            return None
        p = np.array([[x, y, z] for z in (-s, s) for y in (-s, s) for x in (-s, s)], np.float64)
        f = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])
        return PolyMesh(p, np.full(6, 4), f.reshape(-1))
    if t == "Plane":
        w, l = 0.5 * float(_get(prim, "width", time, 2.0)), 0.5 * float(_get(prim, "length", time, 2.0))
        if not (w > 0 and l > 0):
            return None
        # width along x (axis Y or Z) or z (axis X); length along y (axis Z or X) or z (axis Y)
        u, v = {"X": (2, 1), "Y": (0, 2), "Z": (0, 1)}[axis if axis in ("X", "Y", "Z") else "Z"]
        p = np.zeros((4, 3))
        p[:, u] = [-w, w, w, -w]
        p[:, v] = [-l, -l, l, l]
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        order = [0, 1, 2, 3] if normal[{"X": 0, "Y": 1, "Z": 2}.get(axis, 2)] > 0 else [0, 3, 2, 1]
        return PolyMesh(p, np.array([4]), np.array(order))
    if t == "Sphere":
        r = float(_get(prim, "radius", time, 1.0))
        if not r > 0:
            return None
        n, capped = segments(r, tol)
        profile = _arc(0.0, r, 0.0, np.pi, max(n // 2, 3))
    elif t in ("Cylinder", "Cone"):
        r = float(_get(prim, "radius", time, 1.0))
        h = 0.5 * float(_get(prim, "height", time, 2.0))
        if not (r > 0 and h > 0):
            return None
        n, capped = segments(r, tol)
        top = 0.0 if t == "Cone" else r
        profile = np.array([[0.0, -h], [r, -h], [top, h]] + ([[0.0, h]] if t == "Cylinder" else []))
    elif t == "Capsule":
        r = float(_get(prim, "radius", time, 0.5))
        h = 0.5 * float(_get(prim, "height", time, 1.0))
        if not (r > 0 and h >= 0):
            return None
        n, capped = segments(r, tol)
        k = max(n // 4, 2)
        profile = np.concatenate([_arc(-h, r, 0.0, np.pi / 2, k), _arc(h, r, np.pi / 2, np.pi, k)])
    else:
        return None
    pts, counts, idx = _revolve(profile, n)
    return PolyMesh(_orient(pts, axis), counts, idx, capped)


def is_implicit(prim: Usd.Prim) -> bool:
    return prim.GetTypeName() in TYPES and prim.IsA(UsdGeom.Gprim)
