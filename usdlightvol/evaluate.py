"""Runtime reference: what a shader computes from the authored bake, L0 + dot(L1, n).

Reads only the attributes the bake authored (lightVolume:worldToLocal, atlas:file, uvwMin,
uvwScale; pointLightVolume:packed:*) and the atlas they reference.  For each point, among the
volumes that contain it (local coordinates within [-0.5, 0.5]^3) the smallest one in world
volume is used (the densest data); outside every volume the volumes give 0.  Sampling is
trilinear between texel centres, as hardware filtering does:
uvw = uvwMin + saturate(local + 0.5) * uvwScale.  Point light volumes (pointlights.py) are
added everywhere within their range; a light with a baked-shadow slot is multiplied by that
channel of the same volume's mask (shadowatlas.py; 1 outside every volume).
"""
from __future__ import annotations

import os
import warnings
from functools import lru_cache

import numpy as np
from pxr import Usd, UsdGeom

from . import atlas as atlas_io
from . import pointlights, schema, sh, shadowatlas
from .errors import BakeError
from .stageio import open_stage


# points this far outside a volume (local units) still count as inside: surfaces lying on a
# volume's face (walls of a room-sized volume) must not flicker in and out with float rounding
INSIDE_TOLERANCE = 1e-4


@lru_cache(maxsize=8)
def _cached_atlas(path: str, mtime: float, size: int) -> np.ndarray:
    try:
        image = atlas_io.read(path)
    except BakeError:
        raise
    except Exception as e:            # truncated or corrupt file: OpenImageIO / numpy errors
        detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise BakeError(f"{path}: cannot read atlas (truncated or corrupt?): {detail}") from None
    if image.ndim != 4 or image.shape[3] != 4 or not image.size:
        raise BakeError(f"{path}: cannot read atlas: unexpected shape {image.shape}")
    return image


def _atlas(path: str) -> np.ndarray:
    """The atlas at path, cached while the file is unchanged (BakeError naming it if unreadable)."""
    try:
        st = os.stat(path)
    except OSError as e:
        raise BakeError(f"{path}: cannot read atlas: {e.strerror}") from None
    return _cached_atlas(path, st.st_mtime, st.st_size)


def _as_stage(stage) -> Usd.Stage:
    if isinstance(stage, Usd.Stage):
        return stage
    if isinstance(stage, (str, os.PathLike)):
        return open_stage(os.fspath(stage))
    raise BakeError(f"stage must be a Usd.Stage or a file path, got {type(stage).__name__}")


def _vectors(name: str, value, n: int | None = None) -> np.ndarray:
    """value as a finite float64 (N, 3) array; with n given, (3,) or (1, 3) broadcast to (n, 3)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise BakeError(f"{name} must be numbers in an (N, 3) array, got {type(value).__name__}") from None
    if n is not None and arr.shape in ((3,), (1, 3)):
        arr = np.broadcast_to(arr.reshape(1, 3), (n, 3))
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = "(N, 3)" if n is None else f"({n}, 3) (one per point) or (3,) (one for all)"
        hint = " (transposed? pass points.T)" if arr.ndim == 2 and arr.shape[0] == 3 and arr.shape[1] != 3 else ""
        raise BakeError(f"{name} must have shape {want}, got {arr.shape}{hint}")
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise BakeError(f"{name}: {int(bad.sum())} row(s) are not finite (NaN or Inf), the first at index {i}: "
                        f"{arr[i].tolist()}")
    return arr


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
    """The prims with an authored lightVolume:atlas:file (baked volumes)."""
    return [p for p in stage.Traverse() if p.GetAttribute(schema.ATLAS_FILE) and
            p.GetAttribute(schema.ATLAS_FILE).HasAuthoredValue()]


def _matrix(prim: Usd.Prim, name: str) -> np.ndarray:
    value = prim.GetAttribute(name).Get() if prim.GetAttribute(name) else None
    try:
        m = np.array(value, np.float64).reshape(4, 4)
    except (TypeError, ValueError):
        raise BakeError(f"{prim.GetPath()}: {name} is not a 4x4 matrix (re-bake the stage)") from None
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) == 0:
        raise BakeError(f"{prim.GetPath()}: {name} is not finite or singular (re-bake the stage)")
    return m


def _islands(prim: Usd.Prim, name: str) -> np.ndarray:
    value = prim.GetAttribute(name).Get() if prim.GetAttribute(name) else None
    arr = np.array(value if value is not None else [], np.float64)
    if arr.shape != (3, 3) or not np.all(np.isfinite(arr)):
        raise BakeError(f"{prim.GetPath()}: {name} must be three float3 values (re-bake the stage)")
    return arr


def evaluate_sh(stage: Usd.Stage | str | os.PathLike, points) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) at world points (N, 3) from the authored bake (0 outside every
    volume), plus the packed point lights.  BakeError for points of another shape, NaN / Inf
    points, or an unreadable atlas; a warning when the stage has nothing baked."""
    stage = _as_stage(stage)
    points = _vectors("points", points)
    n = len(points)
    L0 = np.zeros((n, 3))
    L1 = np.zeros((n, 3, 3))
    best = np.full(n, np.inf)
    slot_masks = np.ones((n, 4))            # baked-shadow channels of the volume used (1: none)
    volumes = baked_volumes(stage)
    for prim in volumes:
        w2l = _matrix(prim, schema.WORLD_TO_LOCAL)
        asset = prim.GetAttribute(schema.ATLAS_FILE).Get()
        path = asset.resolvedPath if hasattr(asset, "resolvedPath") else ""
        if not path:
            raise BakeError(f"{prim.GetPath()}: atlas file not found: {getattr(asset, 'path', asset)}")
        mins = _islands(prim, schema.UVW_MIN)
        scales = _islands(prim, schema.UVW_SCALE)
        local = points @ w2l[:3, :3] + w2l[3, :3]
        inside = np.all(np.abs(local) <= 0.5 + INSIDE_TOLERANCE, axis=1)
        world_volume = 1.0 / abs(np.linalg.det(w2l[:3, :3]))
        take = inside & (world_volume < best)
        if not take.any():
            continue
        best[take] = world_volume
        image = _atlas(path)
        rel = np.clip(local[take] + 0.5, 0.0, 1.0)
        tex = [sample_trilinear(image, mins[t] + rel * scales[t]) for t in range(3)]
        l0, l1 = atlas_io.untextures(*tex)
        L0[take] = l0
        L1[take] = l1
        slot_masks[take] = shadowatlas.sample(prim, image, rel, sample_trilinear)
    runtime = [pointlights.read_authored(p) for p in stage.Traverse()
               if p.GetAttribute(pointlights.ATTR_KIND) and p.GetAttribute(pointlights.ATTR_KIND).HasAuthoredValue()
               and schema.has_point_light_volume_api(p)
               and UsdGeom.Imageable(p).ComputeVisibility() != UsdGeom.Tokens.invisible]
    if not volumes and not runtime:
        name = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
        warnings.warn(f"{name}: no baked light volumes and no packed point lights: evaluate gives zeros "
                      "(run usdlightvol.bake first)", UserWarning, stacklevel=3)
    if runtime and n:
        shadow = shadowatlas.light_factors(runtime, slot_masks)     # None: no baked shadows
        p0, p1 = pointlights.evaluate_lights(runtime, points, **({} if shadow is None else {"shadow": shadow}))
        L0 += p0
        L1 += p1
    return L0, L1


def evaluate(stage: Usd.Stage | str | os.PathLike, points, normals) -> np.ndarray:
    """(N, 3) RGB L0 + dot(L1, n) = irradiance / pi, as a shader computes it, at world points.

    points   (N, 3) world positions (stage units); NaN or Inf is a BakeError
    normals  (N, 3) surface normals, or one (3,) normal for every point; normalised here,
             zero-length normals are a BakeError
    A stage without baked volumes warns (UserWarning) and gives zeros."""
    stage = _as_stage(stage)
    pts = _vectors("points", points)
    n = _vectors("normals", normals, len(pts))
    length = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(length == 0):
        raise BakeError(f"normals: {int((length == 0).sum())} normal(s) have zero length, the first at index "
                        f"{int(np.argmax(length[:, 0] == 0))}")
    L0, L1 = evaluate_sh(stage, pts)
    return sh.evaluate(L0, L1, n / length)
