"""What a bake produced: per volume its values ready to store (BakedVolume), and what the
caller gets back (VolumeStats, BakeResult)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd

from usdlightvol.errors import BakeError
from usdlightvol.options import doc_field, documented
from usdlightvol.pipeline.workunits import VolumeResults
from usdlightvol.store import vdb
from usdlightvol.transport import validity
from usdlightvol.transport.integrator import ProbeResult
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume

log = logging.getLogger("usdlightvol")


@dataclass
class BakedVolume:
    """One volume's values as they will be stored: traced now (`fresh`) or kept from an earlier bake."""

    vol: LightVolume
    L0: np.ndarray  # (N, 3) radiance; voxels inside geometry filled from valid neighbours
    L1: np.ndarray  # (N, 3, 3) [channel, axis]
    valid: np.ndarray  # (N,) 1.0 valid, 0.0 inside geometry
    rays: int = 0
    seconds: float = 0.0  # wall seconds of its work units
    invalid: int = 0  # voxels found inside geometry
    fresh: bool = True  # traced by this bake (False: kept)
    res: ProbeResult | None = None  # the integrator's result (standard errors, samples); None when kept

    @property
    def samples(self) -> float:
        """Mean direction samples over the voxels traced (0 when kept)."""
        traced = self.res.samples[self.res.samples > 0] if self.res is not None else np.zeros(0)
        return float(traced.mean()) if len(traced) else 0.0

    @property
    def error(self) -> tuple[float, float]:
        """Estimated relative RMS error of (L0, L1) over the valid voxels ((0, 0) when kept)."""
        return self.res.summary_error(self.valid > 0) if self.res is not None else (0.0, 0.0)


def black_volume(b: BakedVolume, lit: bool) -> str | None:
    """A warning for a volume traced black where a user would not expect it: every voxel inside
    geometry (nothing to fill them from), or, in a scene with light, no light on any voxel."""
    n = len(b.valid)
    if n and not np.any(b.valid > 0):
        return (
            f"{b.vol.path}: all {n} voxel{'s' if n != 1 else ''} are inside geometry, so the volume is black; "
            "move it out of the geometry or raise its resolution (lightVolume:resolution or voxelsPerMeter)"
        )
    if n and lit and not np.any(b.L0 > 0):
        return (
            f"{b.vol.path}: no light reaches any of its {n} voxel{'s' if n != 1 else ''}, so the volume is black; "
            "check that a light can reach it (walls between, light linking)"
        )
    return None


FLOAT32_MAX = float(np.finfo(np.float32).max)  # the .vdb grids and lightVolume:stats:meanL0 are float32


def traced_volume(
    vol: LightVolume, got: VolumeResults, target_error: float | None, brightest: str = ""
) -> tuple[BakedVolume, str]:
    """A volume traced now: invalid voxels filled, values checked finite and within float32
    (else a BakeError naming the volume and `brightest`, the scene's brightest light); and '' or
    'k of n voxels, worst e' for the valid voxels that missed target_error."""
    res = got.res
    valid = ~validity.invalid_after(res.backface, res.L0)
    L0, L1 = res.L0, res.L1
    if not valid.all():
        both = validity.fill_invalid(np.concatenate([L0, L1.reshape(-1, 9)], axis=1), valid, vol.resolution)
        L0, L1 = both[:, :3], both[:, 3:].reshape(-1, 3, 3)
    if not (np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))):
        raise BakeError(f"{vol.path}: the bake produced non-finite values (please report this scene)")
    peak = float(max(np.abs(L0).max(initial=0.0), np.abs(L1).max(initial=0.0)))
    if peak > FLOAT32_MAX:
        raise BakeError(
            f"{vol.path}: the baked light reaches {peak:.3g}, beyond the float32 range of its .vdb "
            f"({FLOAT32_MAX:.3g}); {brightest or 'a light'} is far too bright: lower its inputs:intensity or "
            "inputs:exposure"
        )
    miss = _missed(res, valid, target_error) if target_error is not None else ""
    baked = BakedVolume(vol, L0, L1, valid.astype(np.float64), got.rays, got.seconds, int((~valid).sum()), True, res)
    return baked, miss


def kept_volume(prim: Usd.Prim, vol: LightVolume) -> BakedVolume | None:
    """A volume whose earlier results are kept (lightVolume:bake = false, or an unchanged inputs
    hash): its VDB read back, or None when it has none."""
    attr = prim.GetAttribute(schema.VDB_FILE)
    asset = attr.Get() if attr else None
    if not isinstance(asset, Sdf.AssetPath) or not asset.resolvedPath:
        return None
    try:
        data = vdb.read(asset.resolvedPath)
    except (RuntimeError, KeyError, OSError, ValueError) as e:
        raise BakeError(f"{prim.GetPath()}: cannot read its earlier results {asset.resolvedPath}: {e}") from None
    L0 = data["L0"].astype(np.float64)
    vol.resolution = tuple(data["resolution"])
    valid = (np.asarray(data["validity"]) > 0.5).astype(np.float64)  # as traced: its validity grid
    return BakedVolume(vol, L0, data["L1"].astype(np.float64), valid, invalid=int((valid == 0).sum()), fresh=False)


def warn(warnings: list[str], msg: str) -> None:
    """A problem that does not stop the bake: kept for BakeResult.warnings and logged."""
    warnings.append(msg)
    log.warning(msg)


def _missed(res: ProbeResult, valid: np.ndarray, target: float) -> str:
    """'k of n voxels, worst e' for the traced valid voxels above the target error ('' if none)."""
    traced = valid & (res.samples > 0)
    err = res.error()[traced]
    bad = err > target
    if not bad.any():
        return ""
    worst = float(err.max())
    return f"{int(bad.sum())} of {int(traced.sum())} voxels, worst {worst:.3g}"


@documented
@dataclass
class VolumeStats:
    """One volume's result."""

    path: str = doc_field(doc="Prim path of the volume.")
    resolution: tuple[int, int, int] = doc_field(doc="Voxels per local axis (x, y, z).")
    voxels: int = doc_field(doc="Voxel count.")
    rays: int = doc_field(doc="Rays traced for it (closest-hit and shadow rays).")
    seconds: float = doc_field(
        doc="Seconds spent tracing it: the wall seconds of its work units, summed (units "
        "on several threads or workers overlap)."
    )
    invalid: int = doc_field(doc="Voxels found inside geometry and filled from valid neighbours.")
    mean_L0: list[float] = doc_field(doc="Mean L0 over its voxels (RGB, radiance units of the stage's lights).")
    baked: bool = doc_field(doc="False when lightVolume:bake is false and earlier results were kept.")
    vdb_file: str = doc_field("", "Its OpenVDB file (absolute path when baked now, the authored asset path when kept).")
    samples: float = doc_field(0.0, "Mean direction samples per traced voxel.")
    error_L0: float = doc_field(0.0, "Estimated relative RMS error of L0 (see ProbeResult.summary_error).")
    error_L1: float = doc_field(0.0, "Estimated relative RMS error of L1, relative to the mean L0.")
    reason: str = doc_field(
        "",
        "Why it was baked or kept: 'no earlier bake', 'changed: lights, ...', 'forced', "
        "'unchanged' (kept), 'lightVolume:bake is false' (kept).",
    )


@documented
@dataclass
class BakeResult:
    """What a bake wrote and what it cost."""

    layer: str = doc_field(
        doc="The layer that holds the results: a file path, or a live stage's edit target identifier."
    )
    atlas_file: str = doc_field(doc="Absolute path of the packed atlas (.exr).")
    volumes: list[VolumeStats] = doc_field(doc="Per volume statistics, in stage order.")
    rays: int = doc_field(doc="Rays traced in total.")
    seconds: float = doc_field(doc="Wall seconds of the whole bake.")
    trace_seconds: float = doc_field(doc="Wall seconds spent tracing.")
    lights: int = doc_field(doc="UsdLux lights baked (runtime point-light volumes not counted).")
    triangles: int = doc_field(doc="Triangles in the traced scene.")
    warnings: list[str] = doc_field(factory=list, doc="One line each: problems that did not stop the bake.")
    point_lights: list[str] = doc_field(
        factory=list, doc="Prim paths of the lights packed for run time (PointLightVolumeAPI)."
    )
    samples: int = doc_field(
        0,
        "Direction samples per voxel and round actually used (options.samples rounded "
        "up to a multiple of the sampler's replicates).",
    )
    atlas_fill: float = doc_field(0.0, "Fill ratio of the atlas: island texels / atlas texels.")
    approximations: list[str] = doc_field(
        factory=list,
        doc="One line each, with counts: what the scene read approximated or ignored (shaders, textures, subdivision).",
    )
    cache: object = doc_field(
        None,
        "The radiance cache's cache.CacheStats (cells, rays, seconds, bake lookups "
        "found / missed), None when the bake used none.",
    )
    options: dict = doc_field(
        factory=dict,
        doc="The options that change the numbers, as the bake used them "
        "(options.NUMBERS: samples rounded, the cache off with max_depth, "
        "the technique switches), as in the inputs hash.",
    )
    layouts: list[dict] = doc_field(
        factory=list,
        doc="Per volume laid out by the lighting (resolutionMode lighting): path, pilot and parent "
        "grids, children, voxels, budget, atlas texels, predicted interpolation error, pilot seconds "
        "(pipeline/resolution.py).",
    )

    @property
    def voxels(self) -> int:
        """Voxels baked now (kept volumes not counted)."""
        return sum(v.voxels for v in self.volumes if v.baked)

    @property
    def rays_per_second(self) -> float:
        """Rays per wall second of tracing."""
        return self.rays / self.trace_seconds if self.trace_seconds > 0 else 0.0
