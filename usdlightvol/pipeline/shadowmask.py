"""Baked shadows of point light volumes: per voxel, the visible fraction of a light's emitter.

For a light with `pointLightVolume:bakedShadows` and a slot (slots.py), and every volume its
cull range reaches, the mask grid covers the volume's unit cube at
max(1, round(R * lightVolume:shadowsScale)) voxels per axis (centres placed as the SH voxels')
and holds at each voxel centre p

    V(p) = int_E vis(p, w) dw / int_E dw          in [0, 1]

the fraction of the solid angle the emitter E subtends at p that no geometry hides.  E is the
light's emitting shape as the runtime packs it: the source sphere of a point light or a spot
(unshaped; the cone stays analytic), the lit side of a rect or disk.  The runtime multiplies
the light's analytic L0 and L1 by the trilinearly interpolated V.

Estimator: the light's own sampler (lights.py: cone sampling of a sphere, spherical-rectangle
or area sampling of a rect, area sampling of a disk) at unit radiance, so a sample's `value` is
its solid-angle weight and sum(value * vis) / sum(value) is V whatever the sampler; shadow rays
through Tracer.occluded (batched, the same Embree scene as the volume bake, ending short of the
emitter by the local float bound).  Directions come from 8 independently scrambled Sobol
replicates, digitally shifted per voxel (sequence.ProbeSequence); the standard error is the
spread of the 8 replicate fractions / sqrt(8), as for the SH grids.

Where the emitter is not seen at all (behind a one-sided emitter, inside a sphere) V = 1: the
light gives nothing there.  Voxels farther from the light than its range plus half a mask
voxel's diagonal are not traced (V = 1).  Lights sharing a slot have disjoint ranges; each
voxel takes the light it lies deepest in (smallest distance / range).  `blur` is the optional
3x3x3 [1, 2, 1] / 4 filter per axis (edge voxels repeated), for the atlas copy only (bake
option shadow_blur, off by default); the VDB keeps the raw fraction.
"""

from __future__ import annotations

import logging
import math
import os
import time as _time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd

from usdlightvol.errors import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.light import Light
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric.sequence import ProbeSequence
from usdlightvol.options import DEFAULT_SHADOW_SAMPLES as DEFAULT_SAMPLES  # shadow rays per voxel and light
from usdlightvol.runtime.pointlights import PackedLight
from usdlightvol.store.slots import SLOTS
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.schema import SHADOWS_SCALE
from usdlightvol.usd.volumes import MAX_VOXELS, LightVolume, as_resolution

log = logging.getLogger("usdlightvol")


REPLICATES = 8
_RAYS_PER_TASK = 1 << 17


def shadows_scale(prim: Usd.Prim, time=Usd.TimeCode.Default()) -> float:
    """The volume's lightVolume:shadowsScale (fallback 1); BakeError unless finite and > 0."""
    attr = prim.GetAttribute(SHADOWS_SCALE)
    value = attr.Get(time) if attr and attr.HasAuthoredValue() else 1.0
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise BakeError(f"{prim.GetPath()}: {SHADOWS_SCALE} must be > 0 and finite, got {value}")
    return value


def mask_resolution(resolution: Iterable[float], scale: float) -> tuple[int, int, int]:
    """max(1, round(R * scale)) per axis."""
    return as_resolution(max(1, int(round(r * scale))) for r in resolution)


def emitter(light: PackedLight, origin: np.ndarray) -> Light:
    """The packed light's emitting shape at unit radiance in the bake frame (world - origin)."""
    one = np.ones(3)
    centre = np.asarray(light.position, np.float64) - origin
    if light.kind in ("point", "spot"):
        return SphereLight(light.path, one, centre=centre, radius=float(light.size))
    shape = "rect" if light.kind == "rect" else "disk"
    return AreaLight(
        light.path,
        one,
        centre=centre,
        ex=np.asarray(light.axis_u, np.float64),
        ey=np.asarray(light.axis_v, np.float64),
        shape=shape,
    )


def visible_fraction(
    tracer: Tracer,
    light: Light,
    points: np.ndarray,
    *,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    stream: int = 0,
    threads: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(V (N,), standard error (N,)) of the light's emitter at points (N, 3) (bake frame).

    samples is rounded up to a multiple of 8 (the replicates); stream selects independent
    per-voxel shifts (one per volume and light)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(points)
    frac, se = np.ones(n), np.zeros(n)
    if n == 0:
        return frac, se
    per = max(1, -(-int(samples) // REPLICATES))
    seq = ProbeSequence(REPLICATES, per, 2, seed)
    seq.block(0)  # build the table once, before the threads
    step = max(1, _RAYS_PER_TASK // (REPLICATES * per))

    def run(start: int) -> None:
        idx = np.arange(start, min(start + step, n))
        u = seq.numbers(idx, stream, 0)  # probe, replicate, point
        p = np.repeat(points[idx], REPLICATES * per, axis=0)
        s = light.sample(p, u)
        w = np.where(np.isfinite(s.value).all(axis=1), s.value.sum(axis=1), 0.0)
        lit = w > 0
        vis = np.zeros(len(p))
        if lit.any():
            blocked = tracer.occluded(p[lit], s.wi[lit], s.dist[lit])
            vis[lit] = ~blocked
        w = w.reshape(len(idx), REPLICATES, per)
        num = (w * vis.reshape(w.shape)).sum(axis=2)
        den = w.sum(axis=2)
        rep = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)  # (V, K) replicate fractions
        tot = den.sum(axis=1)
        frac[idx] = np.where(tot > 0, num.sum(axis=1) / np.where(tot > 0, tot, 1.0), 1.0)
        se[idx] = rep.std(axis=1, ddof=1) / np.sqrt(REPLICATES)

    starts = list(range(0, n, step))
    workers = min(threads or os.cpu_count() or 1, len(starts))
    if workers <= 1:
        for s0 in starts:
            run(s0)
    else:
        with ThreadPoolExecutor(workers) as pool:
            list(pool.map(run, starts))
    return np.clip(frac, 0.0, 1.0), se


@dataclass
class VolumeMask:
    """One volume's shadow mask: channel s = the visible fraction of the slot-s light(s)."""

    path: str
    world: np.ndarray  # (4, 4) the volume's local -> world
    resolution: tuple[int, int, int]  # mask voxels per axis
    values: np.ndarray  # (N, 4) raw V, flat x-fastest; 1 where no light
    stderr: np.ndarray  # (N, 4) standard error of V (0 where not traced)
    lights: list[list[str]] = field(default_factory=lambda: [[] for _ in range(SLOTS)])
    pairs: int = 0  # voxel x light pairs traced
    rays: int = 0
    seconds: float = 0.0

    @property
    def grid(self) -> LightVolume:
        """The mask as a LightVolume (its voxel centres and index-to-world transform)."""
        return LightVolume(self.path, self.world, self.resolution)


def bake_volume(
    volume: LightVolume,
    scale: float,
    lights: list[PackedLight],
    tracer: Tracer,
    origin: np.ndarray,
    *,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    volume_index: int = 0,
    threads: int | None = None,
) -> VolumeMask | None:
    """The mask of one volume for the shadowed, slotted lights (shadow_slot 0-3) that reach
    it; None when none does.  origin: the bake frame's origin (Scene.origin)."""
    res = mask_resolution(volume.resolution, scale)
    if int(np.prod(res)) > MAX_VOXELS:
        raise BakeError(
            f"{volume.path}: shadow mask resolution {res} exceeds {MAX_VOXELS:.0e} voxels; lower {SHADOWS_SCALE}"
        )
    grid = LightVolume(volume.path, volume.world, res)
    centres = grid.centres_world()
    half_diag = 0.5 * float(np.linalg.norm(volume.world[:3, :3].T @ (1.0 / np.array(res, np.float64))))
    n = len(centres)
    values, stderr = np.ones((n, SLOTS)), np.zeros((n, SLOTS))
    mask = VolumeMask(volume.path, volume.world, res, values, stderr)
    t0, rays0 = _time.perf_counter(), tracer.rays
    reached = False
    for slot in range(SLOTS):
        mine = [lt for lt in lights if lt.shadow_slot == slot and lt.range > 0]
        if not mine:
            continue
        depth = np.stack([np.linalg.norm(centres - np.asarray(lt.position), axis=1) / lt.range for lt in mine])
        owner = np.argmin(depth, axis=0)
        for k, lt in enumerate(mine):
            sel = np.nonzero((owner == k) & (depth[k] * lt.range < lt.range + half_diag))[0]
            if not len(sel):
                continue
            reached = True
            mask.lights[slot].append(lt.path)
            stream = (volume_index * 64 + slot * 8 + k) & 0x7FFFFFFF
            f, e = visible_fraction(
                tracer,
                emitter(lt, origin),
                centres[sel] - origin,
                samples=samples,
                seed=seed,
                stream=stream,
                threads=threads,
            )
            values[sel, slot], stderr[sel, slot] = f, e
            mask.pairs += len(sel)
    if not reached:
        return None
    mask.rays, mask.seconds = tracer.rays - rays0, _time.perf_counter() - t0
    if not (np.all(np.isfinite(values)) and values.min() >= 0.0 and values.max() <= 1.0):
        raise BakeError(f"{volume.path}: the shadow mask is not finite in [0, 1] (please report this scene)")
    return mask


def bake_masks(
    stage: Usd.Stage,
    volumes: list[LightVolume],
    lights: list[PackedLight],
    tracer: Callable[[], Tracer],
    origin: np.ndarray,
    *,
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    threads: int | None = None,
    time=Usd.TimeCode.Default(),
    progress=None,
) -> dict[str, VolumeMask]:
    """{volume path: VolumeMask} for the volumes that a slotted shadowed light reaches.
    tracer() gives the scene's tracer (built on first use: a bake without shadowed lights
    builds none); progress(status) is called before each volume (it may raise to stop the bake)."""
    slotted = [lt for lt in lights if lt.shadow_slot >= 0]
    out: dict[str, VolumeMask] = {}
    if not slotted:
        return out
    for vi, vol in enumerate(volumes):
        if progress is not None:
            progress(f"shadow masks: {vol.path} ({vi + 1} of {len(volumes)})")
        scale = shadows_scale(stage.GetPrimAtPath(vol.source), time)
        mask = bake_volume(
            vol, scale, slotted, tracer(), origin, samples=samples, seed=seed, volume_index=vi, threads=threads
        )
        if mask is not None:
            out[vol.path] = mask
            log.info(
                f"{vol.path}: shadow mask {mask.resolution}, {mask.pairs} voxel x light pairs, "
                f"{mask.seconds:.3f} s ({1e6 * mask.seconds / max(mask.pairs, 1):.1f} us per voxel and light)"
            )
    return out
