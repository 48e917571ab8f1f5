"""Runtime reference: what a shader computes from the authored bake, E(n)/pi.

Reads what the bake authored (atlas:file, uvwMin, uvwScale, bakedRotation, and worldToLocal
when bakedRotation is missing; pointLightVolume:packed:*), the volumes' run-time inputs
(weight, additive, color, intensity, smoothBlending) and their *current* world transforms,
and the atlas.  Volumes are blended as the reference system's shader does (blend.py: additive
first, then the two highest-weight regular volumes with an edge mask; outside every volume
0); a volume moved or rotated after its bake keeps its lighting (L1 rotated by the inverse
baked times the current rotation).  Sampling is trilinear between texel centres, as hardware
filtering does.  Point light volumes (pointlights.py) are added everywhere within their range.
The mode (modes.py) turns the summed L0, L1 into E(n)/pi: linear L0 + dot(L1, n) (default),
geomerics or zh3.
Inside regular volumes, a light with a baked-shadow slot is multiplied by that channel of
the volumes' masks, blended with the same weights as the SH (shadowatlas.py; additive volumes
carry no masks; 1 outside every regular volume).
"""

from __future__ import annotations

import os
import warnings
from functools import lru_cache

import numpy as np
from pxr import Usd, UsdGeom

from usdlightvol.errors import BakeError
from usdlightvol.runtime import blend, modes, pointlights
from usdlightvol.runtime.blend import sample_trilinear  # noqa: F401  (re-exported)
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import shadowatlas
from usdlightvol.usd import schema
from usdlightvol.usd.inputs import volume_settings
from usdlightvol.usd.stage import open_stage

# points this far outside a volume (local units) still count as inside: surfaces lying on a
# volume's face (walls of a room-sized volume) must not flicker in and out with float rounding
INSIDE_TOLERANCE = blend.INSIDE_TOLERANCE


@lru_cache(maxsize=8)
def _cached_atlas(path: str, mtime: float, size: int) -> np.ndarray:
    try:
        image = atlas_io.read(path)
    except BakeError:
        raise
    except Exception as e:  # truncated or corrupt file: OpenImageIO / numpy errors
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
        raw = np.asarray(value)
        if np.iscomplexobj(raw) or (raw.dtype == object and any(isinstance(x, complex) for x in raw.flat)):
            raise BakeError(f"{name} must be real numbers, got complex values")
        arr = np.asarray(raw, dtype=np.float64)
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
        raise BakeError(
            f"{name}: {int(bad.sum())} row(s) are not finite (NaN or Inf), the first at index {i}: {arr[i].tolist()}"
        )
    return arr


def baked_volumes(stage: Usd.Stage) -> list[Usd.Prim]:
    """The prims with an authored lightVolume:atlas:file (baked volumes)."""
    return [
        p
        for p in stage.Traverse()
        if p.GetAttribute(schema.ATLAS_FILE) and p.GetAttribute(schema.ATLAS_FILE).HasAuthoredValue()
    ]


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


def _matrix3(prim: Usd.Prim, name: str) -> np.ndarray | None:
    attr = prim.GetAttribute(name)
    value = attr.Get() if attr and attr.HasAuthoredValue() else None
    if value is None:
        return None
    try:
        m = np.array(value, np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise BakeError(f"{prim.GetPath()}: {name} is not a 3x3 matrix (re-bake the stage)") from None
    if not np.all(np.isfinite(m)) or not np.allclose(m @ m.T, np.eye(3), atol=1e-4):
        raise BakeError(f"{prim.GetPath()}: {name} is not a finite rotation (re-bake the stage)")
    return m


def runtime_volumes(stage: Usd.Stage, time=Usd.TimeCode.Default()) -> tuple[list[blend.RuntimeVolume], list[str]]:
    """The baked volumes as blend.RuntimeVolume records (current transforms and inputs), and the
    resolved atlas paths they index.  BakeError naming the prim for damaged outputs."""
    xf = UsdGeom.XformCache(time)
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    out: list[blend.RuntimeVolume] = []
    atlases: list[str] = []
    for prim in baked_volumes(stage):
        if not prim.IsActive() or UsdGeom.Imageable(prim).ComputeVisibility(time) == UsdGeom.Tokens.invisible:
            continue
        w2l_baked = _matrix(prim, schema.WORLD_TO_LOCAL)
        asset = prim.GetAttribute(schema.ATLAS_FILE).Get()
        path = asset.resolvedPath if hasattr(asset, "resolvedPath") else ""
        if not path:
            raise BakeError(f"{prim.GetPath()}: atlas file not found: {getattr(asset, 'path', asset)}")
        world = (
            np.array(xf.GetLocalToWorldTransform(prim), np.float64).reshape(4, 4)
            if prim.IsA(UsdGeom.Xformable)
            else np.linalg.inv(w2l_baked)
        )
        if not np.all(np.isfinite(world)) or abs(np.linalg.det(world[:3, :3])) == 0:
            raise BakeError(f"{prim.GetPath()}: the current world transform is not finite or singular")
        baked_rot = _matrix3(prim, schema.BAKED_ROTATION)
        if baked_rot is None:
            baked_rot = blend.rotation_of(np.linalg.inv(w2l_baked))
        s = volume_settings(prim, time)
        if path not in atlases:
            atlases.append(path)
        out.append(
            blend.RuntimeVolume(
                path=str(prim.GetPath()),
                world_to_local=np.linalg.inv(world),
                uvw_min=_islands(prim, schema.UVW_MIN),
                uvw_scale=_islands(prim, schema.UVW_SCALE),
                colour=np.array(s[schema.COLOR]) * s[schema.INTENSITY],
                weight=s[schema.WEIGHT],
                additive=s[schema.ADDITIVE],
                inv_edge=blend.inv_edge(world, mpu, s[schema.SMOOTH_BLENDING]),
                rotation=baked_rot.T @ blend.rotation_of(world),
                atlas=atlases.index(path),
                shadow_uvw=shadowatlas.uvw(prim),
            )
        )
    return out, atlases


def runtime_lights(stage: Usd.Stage) -> list:
    """The packed point lights (pointlights.PackedLight) of visible PointLightVolumeAPI prims."""
    return [
        pointlights.read_authored(p)
        for p in stage.Traverse()
        if p.GetAttribute(pointlights.ATTR_KIND)
        and p.GetAttribute(pointlights.ATTR_KIND).HasAuthoredValue()
        and schema.has_point_light_volume_api(p)
        and UsdGeom.Imageable(p).ComputeVisibility() != UsdGeom.Tokens.invisible
    ]


def _timecode(time) -> Usd.TimeCode:
    if time is None:
        return Usd.TimeCode.Default()
    if isinstance(time, Usd.TimeCode):
        return time
    if isinstance(time, bool) or not isinstance(time, (int, float, np.integer, np.floating)) or not np.isfinite(time):
        raise BakeError(f"time must be a finite number or None, got {type(time).__name__} {time!r}")
    return Usd.TimeCode(float(time))


def evaluate_sh(stage: Usd.Stage | str | os.PathLike, points, time=None) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) at world points (N, 3) from the authored bake, blended (0
    outside every volume), plus the packed point lights; the volumes' transforms and inputs at
    USD time `time` (None: default time), so an animated volume carries its lighting along.
    BakeError for points of another shape, NaN / Inf points, or an unreadable atlas; a warning
    when the stage has nothing baked."""
    stage = _as_stage(stage)
    points = _vectors("points", points)
    volumes, paths = runtime_volumes(stage, _timecode(time))
    images = [_atlas(p) for p in paths]
    L0, L1, slot_masks = blend.volume_sh(volumes, images, points, shadows=True)
    runtime = runtime_lights(stage)
    if not volumes and not runtime:
        name = stage.GetRootLayer().realPath or stage.GetRootLayer().identifier
        warnings.warn(
            f"{name}: no baked light volumes and no packed point lights: evaluate gives zeros "
            "(run usdlightvol.bake first)",
            UserWarning,
            stacklevel=3,
        )
    if runtime and len(points):
        shadow = pointlights.light_factors(runtime, slot_masks)  # None: no baked shadows
        if shadow is None:
            p0, p1 = pointlights.evaluate_lights(runtime, points)
        else:
            p0, p1 = pointlights.evaluate_lights(runtime, points, shadow=shadow)
        L0 += p0
        L1 += p1
    return L0, L1


def unit_normals(normals, n: int) -> np.ndarray:
    """normals as (n, 3) unit vectors; BakeError for zero-length or malformed ones.  Each is
    scaled by its largest component before its length is taken, so huge (1e300) or tiny
    (subnormal) normals neither overflow nor underflow."""
    nv = _vectors("normals", normals, n)
    big = np.max(np.abs(nv), axis=1, keepdims=True)
    if np.any(big == 0):
        raise BakeError(
            f"normals: {int((big == 0).sum())} normal(s) have zero length, the first at index "
            f"{int(np.argmax(big[:, 0] == 0))}"
        )
    scaled = nv / big
    return scaled / np.linalg.norm(scaled, axis=1, keepdims=True)


def evaluate(stage: Usd.Stage | str | os.PathLike, points, normals, mode: str = "linear", time=None) -> np.ndarray:
    """(N, 3) RGB E(n)/pi as a shader computes it, at world points.

    points   (N, 3) world positions (stage units); NaN or Inf is a BakeError
    normals  (N, 3) surface normals, or one (3,) normal for every point; normalised here,
             zero-length normals are a BakeError
    mode     "linear" (L0 + dot(L1, n), default), "geomerics" (non-linear L1) or "zh3"
             (hallucinated ZH3); see usdlightvol.runtime.modes
    time     USD time code of the volumes' transforms and inputs (None: default time)
    A stage without baked volumes warns (UserWarning) and gives zeros."""
    modes.check_mode(mode)
    stage = _as_stage(stage)
    pts = _vectors("points", points)
    n = unit_normals(normals, len(pts))
    L0, L1 = evaluate_sh(stage, pts, time)
    return modes.evaluate(L0, L1, n, mode)
