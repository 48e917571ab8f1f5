"""Runtime reference: what a shader computes from the authored bake, L0 + dot(L1, n).

Reads only the attributes the bake authored (lightVolume:worldToLocal, atlas:file, uvwMin,
uvwScale; pointLightVolume:packed:*) and the atlas they reference.  For each point, among the
volumes that contain it (local coordinates within [-0.5, 0.5]^3) the smallest one in world
volume is used (the densest data); outside every volume the volumes give 0.  Sampling is
trilinear between texel centres, as hardware filtering does:
uvw = uvwMin + saturate(local + 0.5) * uvwScale.  Point light volumes (pointlights.py) are
added everywhere within their range.
"""
from __future__ import annotations

import os
from functools import lru_cache

import numpy as np
from pxr import Usd, UsdGeom

from . import atlas as atlas_io
from . import pointlights, schema, sh
from .errors import BakeError
from .stageio import open_stage


# points this far outside a volume (local units) still count as inside: surfaces lying on a
# volume's face (walls of a room-sized volume) must not flicker in and out with float rounding
INSIDE_TOLERANCE = 1e-4


@lru_cache(maxsize=8)
def _atlas(path: str, mtime: float) -> np.ndarray:
    return atlas_io.read(path)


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
                w = (f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1]) * (f[:, 2] if dz else 1 - f[:, 2])
                out += w[:, None] * image[iz, iy, ix]
    return out


def baked_volumes(stage: Usd.Stage) -> list[Usd.Prim]:
    return [p for p in stage.Traverse() if p.GetAttribute(schema.ATLAS_FILE) and
            p.GetAttribute(schema.ATLAS_FILE).HasAuthoredValue()]


def evaluate_sh(stage: Usd.Stage | str, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) at world points from the authored bake (0 outside volumes)."""
    if isinstance(stage, (str, os.PathLike)):
        stage = open_stage(os.fspath(stage))
    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(points)
    L0 = np.zeros((n, 3))
    L1 = np.zeros((n, 3, 3))
    best = np.full(n, np.inf)
    for prim in baked_volumes(stage):
        w2l = np.array(prim.GetAttribute(schema.WORLD_TO_LOCAL).Get(), np.float64).reshape(4, 4)
        asset = prim.GetAttribute(schema.ATLAS_FILE).Get()
        path = asset.resolvedPath
        if not path:
            raise BakeError(f"{prim.GetPath()}: atlas file not found: {asset.path}")
        mins = np.array(prim.GetAttribute(schema.UVW_MIN).Get(), np.float64)
        scales = np.array(prim.GetAttribute(schema.UVW_SCALE).Get(), np.float64)
        local = points @ w2l[:3, :3] + w2l[3, :3]
        inside = np.all(np.abs(local) <= 0.5 + INSIDE_TOLERANCE, axis=1)
        world_volume = 1.0 / abs(np.linalg.det(w2l[:3, :3]))
        take = inside & (world_volume < best)
        if not take.any():
            continue
        best[take] = world_volume
        image = _atlas(path, os.path.getmtime(path))
        rel = np.clip(local[take] + 0.5, 0.0, 1.0)
        tex = [sample_trilinear(image, mins[t] + rel * scales[t]) for t in range(3)]
        l0, l1 = atlas_io.untextures(*tex)
        L0[take] = l0
        L1[take] = l1
    runtime = [pointlights.read_authored(p) for p in stage.Traverse()
               if p.GetAttribute(pointlights.ATTR_KIND) and p.GetAttribute(pointlights.ATTR_KIND).HasAuthoredValue()
               and schema.has_point_light_volume_api(p)
               and UsdGeom.Imageable(p).ComputeVisibility() != UsdGeom.Tokens.invisible]
    if runtime and n:
        p0, p1 = pointlights.evaluate_lights(runtime, points)
        L0 += p0
        L1 += p1
    return L0, L1


def evaluate(stage: Usd.Stage | str, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(N, 3) L0 + dot(L1, n) (irradiance / pi, RGB) at world points for unit normals."""
    L0, L1 = evaluate_sh(stage, points)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return sh.evaluate(L0, L1, np.broadcast_to(n, (len(L0), 3)))
