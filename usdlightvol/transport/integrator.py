"""Light transport at probe points, projected to L1 SH (see sh.py for the convention).

Per probe: S directions w uniform on the sphere (scrambled Sobol sequences, see sequence.py)
each start a path; radiance found along w adds L(w) to L0 and 2 L(w) w to L1 (pdf 1/4pi).
At every vertex, the probe itself included, one light is picked (lightsampler.LightSampler,
its probability in the pdf) and sampled with a shadow ray; radiance that the path's own
direction finds on an emitter (an area light through lighthits, the dome on escape, an
emissive triangle through Embree) is combined with that light sample by multiple importance
sampling, power heuristic, both pdfs per steradian at the same vertex (the direction pdf
1/4pi at the probe, cos/pi at a diffuse surface).  Delta lights and distant lights (which no
ray finds) keep light sampling alone; so do, at the probe, plain spheres and point lights,
whose unoccluded light is known in closed form and serves as a control variate there (see
_probe_direct: unshadowed, their direct light is exact).  Diffuse inter-reflection continues
with cosine sampling and Russian roulette after the second bounce (unbiased, unbounded depth).
With a radiance cache (radiance_cache.py; `with_cache`) a probe's path ends at its first
surface hit: light sampling there, the emitters its next direction finds (MIS as above), and the
cached indirect irradiance times the hit's albedo; a hit outside the cache takes the whole path.
Monte Carlo sums are float64.  Results are deterministic for a seed: every chunk of probes
draws from its own generator seeded by (seed, volume, round, chunk).  Standard errors come from
the spread of independent replicates (see ProbeIntegrator).
"""

from __future__ import annotations

import copy
import functools
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.emitters import EmissiveMesh, emissive_lights
from usdlightvol.lights.hits import LightHits
from usdlightvol.lights.sampler import LightSampler, LightSet, surface_cell_size
from usdlightvol.lights.usdlux import with_solid_angle_threshold
from usdlightvol.numeric import kernels, sampling
from usdlightvol.numeric.sequence import ProbeSequence
from usdlightvol.options import SPHERICAL_RECT_MIN_SOLID_ANGLE
from usdlightvol.scene.scene import Scene
from usdlightvol.transport import stopping, validity
from usdlightvol.transport.trace import Tracer

INV_4PI = 1.0 / (4.0 * np.pi)
RR_START = 2  # bounces before Russian roulette may end a path
PATHS_PER_CHUNK = 1 << 16
# Sobol dimensions: primary direction (0-1), light pick and light sample at the probe (2, 3-4),
# then per bounce b (b < QMC_BOUNCES) the light pick and sample at its hit (5+5b, 6+5b..7+5b)
# and the next direction (8+5b..9+5b); deeper vertices use independent numbers.
QMC_BOUNCES = 2
QMC_PER_VERTEX = 5
QMC_DIMS = QMC_PER_VERTEX * (1 + QMC_BOUNCES)
# Light samples per direction sample at the probe itself (its direct light is the largest term,
# and with many lights one pick per sample leaves L1 noisy): PROBE_LIGHT_SAMPLES shadow-ray-only
# samples once at least MANY_LIGHTS lights are sampled (their picks stratified over the probe's
# pick table, see _lattice), else one; one also where the probe's control variate leaves
# nothing to sample (every light known and unshadowed, see _probe_direct).
PROBE_LIGHT_SAMPLES = 4
MANY_LIGHTS = 16
# The probe's control variate (see _probe_direct) takes its coefficient from this many shadow
# rays per probe and chunk, apart from the estimate.
PILOT_RAYS = 64
# Technique switches are the bake's options (options.py: mis, cache, nee_alone), given to the
# constructor.  mis=False (the benchmark's "no MIS" rows): light sampling alone for every light it
# can pick, rays that find such a light add nothing, rays that find an emitter no light sample
# reaches (a constant dome) add all of it; also unbiased.  With a radiance cache (with_cache) a
# probe's ray that hits a surface takes direct light there (light sampling, alone or with MIS:
# nee_alone) plus the cache's indirect irradiance, instead of the whole path.
# After a voxel ray's hit finds a cache cell, its path ends there.  With nee_alone the hit's
# direct light is light sampling alone (MIS weight 1; unbiased, since every emitter is then
# light-sampled with a pdf > 0 wherever it can light the point) instead of light sampling plus
# one more segment to find emitters (MIS between the two): one closest-hit ray fewer per path.
# Only where every light is of NEE_ALONE_KINDS ((kind, shape)), sampled by solid angle, by its
# map or a delta: emissive meshes, disks and cylinders are sampled by area, and alone their
# 1/d^2 near the receiver costs far more than the ray (measured: 5-13x the standard error in a
# furnace of emissive walls).  Measured at 256 samples: Cornell 16^3 the same error (1.62% /
# 2.07%) in 19% less tracing; outdoor HDRI + sun 2.41% / 3.14% against 2.58% / 3.19% with MIS.
NEE_ALONE_KINDS = (("point", None), ("sphere", None), ("distant", None), ("area", "rect"), ("dome", None))
# Validity comes from a pre-pass of PREPASS_RAYS directions per probe (validity.py tells closed
# prims' back faces from open cards'); probes clearly inside geometry are not baked (they are
# filled from valid neighbours): those whose inside fraction is at least SKIP_INSIDE_FRACTION
# (well above the validity threshold, so borderline probes are baked).
PREPASS_RAYS = 128
PREPASS_FIRST = 16  # directions of the validity pre-pass's first pass (open space decided in these)
PREPASS_FIRST_FRONT = 2  # front-face hits among them a probe in open space has at least (not behind cards)
SKIP_INSIDE_FRACTION = 0.5
_NO_NORMALS = np.zeros((0, 3))  # kernels.nee_weights: a probe (no receiver normal)
_NO_NUMBERS = np.zeros(0)


def replicate_split(samples: int) -> tuple[int, int, int]:
    """(replicates, samples per replicate, samples actually taken) for a requested count: at most
    ProbeIntegrator.REPLICATES independent replicates, the count rounded up to a multiple of them."""
    replicates = min(ProbeIntegrator.REPLICATES, max(1, int(samples)))
    per_replicate = max(1, int(np.ceil(int(samples) / replicates)))
    return replicates, per_replicate, per_replicate * replicates


class ChunkRunner(Protocol):
    """Runs the chunks of one adaptive round elsewhere (pipeline.engines.RoundPool: forked
    worker processes), bit for bit what the integrator's own threads give."""

    def chunks(
        self,
        points: np.ndarray,
        chunks: list[tuple[int, np.ndarray]],
        receiver: str,
        volume_index: int,
        round_index: int,
        progress: Callable[[int], None] | None,
        deadline: float | None,
    ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """(probe ids, replicate means) per chunk, in order."""
        ...


@dataclass
class ProbeResult:
    """Per probe: estimates, their standard errors, validity data and sample counts."""

    L0: np.ndarray  # (N, 3) mean radiance
    L1: np.ndarray  # (N, 3, 3) per channel vector
    se_L0: np.ndarray  # (N, 3) standard error of L0 (from independent replicates)
    se_L1: np.ndarray  # (N, 3, 3) standard error of L1
    backface: np.ndarray  # (N,) inside fraction from the validity pre-pass (validity.inside_fraction; BEHIND < 0)
    samples: np.ndarray  # (N,) direction samples taken per probe
    rounds: int = 1
    target_error: float | None = None  # the adaptive target (relative to the volume's mean L0), if any
    over_target: int = 0  # probes that ended without a verified target (decision error above it, no spread)
    baked: int = 0  # probes sampled (not skipped as inside geometry)

    @property
    def missed_fraction(self) -> float:
        """Fraction of the baked probes that ended without a verified target (0 without one)."""
        return self.over_target / self.baked if self.baked else 0.0

    def error(self, scale: float | None = None) -> np.ndarray:
        """(N,) per-probe error: max(RMS se of L0 over rgb, RMS se of L1 over rgb and axes),
        relative to `scale` (default: the mean L0 over probes and channels)."""
        scale = float(np.mean(self.L0)) if scale is None else scale
        e = np.maximum(np.sqrt(np.mean(self.se_L0**2, axis=1)), np.sqrt(np.mean(self.se_L1**2, axis=(1, 2))))
        return e / scale if scale > 0 else np.where(e > 0, np.inf, 0.0)

    def summary_error(self, mask: np.ndarray | None = None) -> tuple[float, float]:
        """Estimated (L0, L1) relative RMS error over the probes in mask (default all),
        relative to their mean L0."""
        sel = slice(None) if mask is None else mask
        if not np.any(np.ones(len(self.L0), bool)[sel]):
            return 0.0, 0.0
        m = float(np.mean(self.L0[sel]))
        if m <= 0:
            return 0.0, 0.0
        return (float(np.sqrt(np.mean(self.se_L0[sel] ** 2)) / m), float(np.sqrt(np.mean(self.se_L1[sel] ** 2)) / m))


class ProbeIntegrator:
    """Bakes probes.  `samples` is the number of direction samples per probe and per round,
    split into REPLICATES independently randomised Sobol sets whose spread gives an honest
    standard error (randomised QMC converges faster than the per-sample variance says)."""

    REPLICATES = 8

    def __init__(
        self,
        scene: Scene,
        tracer: Tracer,
        samples: int,
        seed: int = 0,
        threads: int | None = None,
        max_depth: int | None = None,
        qmc: bool = True,
        *,
        mis: bool = True,
        nee_alone: bool = True,
        spherical_rect_min_solid_angle: float = SPHERICAL_RECT_MIN_SOLID_ANGLE,
    ):
        self.scene = scene
        self.tracer = tracer
        self.replicates, self.per_replicate, self.samples = replicate_split(samples)
        self.seed = int(seed)
        self.threads = threads or os.cpu_count() or 1
        self.max_depth = max_depth
        self.qmc = qmc
        self.mis = bool(mis)
        self.normals = scene.normals() if len(scene.triangles) else np.zeros((0, 3))
        self.sequence = ProbeSequence(self.replicates, self.per_replicate, QMC_DIMS, self.seed)
        self.eps = tracer.epsilon
        # every emitter behind the one light interface: UsdLux lights (dome included) and one
        # light per emissive mesh prim
        self.emitters = emissive_lights(scene)
        self.lights = [
            with_solid_angle_threshold(light, spherical_rect_min_solid_angle)
            for light in list(scene.lights) + list(self.emitters)
        ]
        for light in self.lights:  # build dome distributions once, before any thread
            if isinstance(light, DomeLight):
                _ = light.map
        self.lightset = LightSet(self.lights)
        self.sampler = LightSampler(self.lights, surface_cell_size(self.lights, tracer))
        n_sampled = sum(1 for light in self.lights if light.light_sampled)
        self.probe_light_samples = PROBE_LIGHT_SAMPLES if n_sampled >= MANY_LIGHTS else 1
        self.light_hits = LightHits(self.lightset)
        self.dome_ids = [i for i, light in enumerate(self.lights) if light.kind == "dome"]
        # scene triangle -> index of its emissive-mesh light (-1: none)
        # and the area pdf of sampling that triangle within its light (EmissiveMesh.pdf_hit)
        self.emitter_of = np.full(len(scene.triangles), -1, np.int64)
        self.emit_area_pdf = np.zeros(len(scene.triangles))
        for i, light in enumerate(self.lights):
            if isinstance(light, EmissiveMesh):
                self.emitter_of[light.tris] = i
                self.emit_area_pdf[light.tris] = light.dist.pmf / light.areas
        # light linking: (lights, prims) bool, None when every light reaches everything
        paths = scene.link_paths or scene.prim_paths
        linked = [light.link is not None for light in self.lights]
        self.link_matrix = None
        if any(linked):
            self.link_matrix = np.ones((len(self.lights), max(len(paths), 1)), bool)
            for i, light in enumerate(self.lights):
                if light.link is not None:
                    self.link_matrix[i, : len(paths)] = [light.illuminates(p) for p in paths]
        self._receivers: dict[str, np.ndarray] = {}
        self.cache = None  # a cache source (for_receiver(path) -> RadianceCache | None): see with_cache
        # after a cache hit, light sampling alone for the hit's direct light (no continuation ray
        # to find emitters) where every emitter is light-sampled (nee_alone)
        self.nee_alone = bool(nee_alone) and all(
            light.light_sampled and (light.kind, getattr(light, "shape", None)) in NEE_ALONE_KINDS
            for light in self.lights
        )

    # -- public ----------------------------------------------------------------------------
    def with_cache(self, cache) -> ProbeIntegrator:
        """This integrator taking the indirect part from a cache wherever a probe's ray hits a
        cached cell; None: whole paths.  `cache` gives each receiver (volume prim path) its own:
        `cache.for_receiver(path)` is a radiance_cache.RadianceCache built with this integrator or
        None (whole paths); a RadianceCache itself serves every receiver; a bake's is a
        pipeline.caches.VolumeCaches, one per volume."""
        other = copy.copy(self)
        other.cache = cache
        return other

    def with_threads(self, threads: int) -> ProbeIntegrator:
        """This integrator running its chunks on `threads` threads (1 in a worker process)."""
        other = copy.copy(self)
        other.threads = max(1, int(threads))
        return other

    def run(
        self,
        points: np.ndarray,
        receiver: str,
        volume_index: int = 0,
        progress: Callable[[int], None] | None = None,
        target_error: float | None = None,
        deadline: float | None = None,
        max_samples: int | None = None,
        resolution: tuple[int, int, int] | None = None,
        pool: ChunkRunner | None = None,
        spacing: float | None = None,
    ) -> ProbeResult:
        """Bake probes at points (N, 3) in the bake frame; receiver = the volume prim path;
        spacing: their voxel edge (stage units) for the validity pre-pass's gap test (None: none).

        One round of `samples` per probe; with target_error, further rounds go only to probes
        that stopping.may_stop does not release (decided on the neighbours' variance, never the
        probe's own: stopping.decision_error, over the 3x3x3 neighbourhood when `resolution`
        (rx, ry, rz) says the points are that grid in x-fastest order), until max_samples per
        probe.  Each round continues every
        probe's low-discrepancy sequence (sequence.py).  `deadline` (time.perf_counter() value)
        stops early with the best estimate so far (the first round always completes).  The
        result counts the probes left above the target (ProbeResult.over_target).  `pool` (an
        engine's RoundPool) runs the rounds' chunks on worker processes, bit for bit the same."""
        n = len(points)
        rep_sums = np.zeros((n, self.replicates, 12))  # per probe and replicate: sum of round means
        blocks = np.zeros(n, np.int64)  # rounds taken per probe
        inside = self.backface_fraction(points, spacing) if len(self.scene.triangles) else np.zeros(n)
        skipped = inside >= SKIP_INSIDE_FRACTION
        active = np.nonzero(~skipped)[0]
        rounds = 0
        result = self._result(rep_sums, blocks, inside, 0)
        decision = np.zeros(n)
        while len(active):
            self._round(
                points,
                active,
                receiver,
                volume_index,
                rounds,
                rep_sums,
                blocks,
                progress,
                deadline if rounds else None,
                pool,
            )
            rounds += 1
            result = self._result(rep_sums, blocks, inside, rounds)
            if target_error is None:
                break
            decision = stopping.decision_error(result.error(), result.samples, ~skipped, resolution)
            if deadline is not None and time.perf_counter() > deadline:
                break
            more = ~stopping.may_stop(decision, blocks, target_error) & ~skipped
            if max_samples is not None:
                more &= result.samples + self.samples <= max_samples
            active = np.nonzero(more)[0]
        result.baked = int((~skipped).sum())
        if target_error is not None:
            result.target_error = float(target_error)
            met = (decision > 0) & (decision <= target_error)  # no spread seen: the error is unknown
            result.over_target = int((~met & ~skipped).sum())
        return result

    @functools.cached_property
    def closed(self) -> np.ndarray:
        """(T,) bool: the triangle's prim is closed (validity.closed_triangles), made on first use."""
        return validity.closed_triangles(self.scene.vertices, self.scene.triangles, self.scene.prim_of)

    def backface_fraction(self, points: np.ndarray, spacing: float | None = None) -> np.ndarray:
        """(N,) validity.inside_fraction of PREPASS_RAYS uniform directions (a fixed Sobol set)
        per probe: first hits on back faces of closed single-sided prims, or on any
        single-sided back faces where they surround the probe (closest hits only); with the
        voxel edge `spacing` (stage units), also the probes squeezed into gaps (validity.SQUEEZED).

        In two passes: the first PREPASS_FIRST directions (the Sobol set's first points, a
        stratified subset) decide a probe in open space: no back face, front faces in at least
        PREPASS_FIRST_FRONT of them (not behind the cards) and no hit within SQUEEZE_DISTANCE
        voxel edges: its fraction is 0 (valid).  Only the others take all PREPASS_RAYS."""
        near_t = np.inf if spacing is None else validity.SQUEEZE_DISTANCE * float(spacing)
        dirs = sampling.uniform_sphere(sampling.sobol_table(PREPASS_RAYS, 2, self.seed + 1))
        out = np.zeros(len(points))
        shut = self.closed

        def fractions(idx: np.ndarray, k: int, key: int) -> tuple[np.ndarray, ...]:
            """(closed back, open back, front, near) fractions over the first k directions."""
            step = max(1, PATHS_PER_CHUNK // k)
            res = np.zeros((4, len(idx)))

            def work(s):
                self.tracer.salt(self.seed, 0xA11D, key, s)  # its cut-out / transparency numbers
                p = np.repeat(points[idx[s : s + step]], k, axis=0)
                d = np.tile(dirs[:k], (len(p) // k, 1))
                h = self.tracer.closest(p, d)
                tri = np.where(h.hit, h.prim, 0)
                back = h.hit & (np.einsum("ij,ij->i", self.normals[tri], d) > 0) & ~self.scene.double_sided[tri]
                for row, flags in enumerate(
                    (back & shut[tri], back & ~shut[tri], h.hit & ~back, h.hit & (h.t < near_t))
                ):
                    res[row, s : s + step] = flags.reshape(-1, k).mean(axis=1)

            self._for_each(work, range(0, len(idx), step))
            return tuple(res)

        closed, opened, front, near = fractions(np.arange(len(points)), PREPASS_FIRST, 0)
        rest = np.nonzero((closed + opened > 0) | (front * PREPASS_FIRST < PREPASS_FIRST_FRONT) | (near > 0))[0]
        if len(rest):
            closed, opened, front, near = fractions(rest, PREPASS_RAYS, 1)
            out[rest] = validity.inside_fraction(closed, opened, front, None if spacing is None else near)
        return out

    def _result(self, rep_sums, blocks, inside, rounds) -> ProbeResult:
        """Estimates from the replicates' running sums: each replicate's mean over its rounds,
        the mean of those, and their spread / sqrt(K) as the standard error; `inside` is the
        validity pre-pass's inside fraction."""
        n, k = rep_sums.shape[:2]
        rep_means = rep_sums / np.maximum(blocks, 1)[:, None, None]
        mean = rep_means.mean(axis=1)
        se = rep_means.std(axis=1, ddof=1) / np.sqrt(k) if k > 1 else np.zeros((n, 12))
        samples = blocks * self.samples
        return ProbeResult(
            mean[:, :3].copy(),
            mean[:, 3:].reshape(n, 3, 3).copy(),
            se[:, :3].copy(),
            se[:, 3:].reshape(n, 3, 3).copy(),
            inside.copy(),
            samples.astype(np.int64),
            rounds,
        )

    def _round(
        self, points, active, receiver, volume_index, round_index, rep_sums, blocks, progress, deadline, pool=None
    ):
        per_chunk = max(1, PATHS_PER_CHUNK // self.samples)
        chunks = [(i, active[s : s + per_chunk]) for i, s in enumerate(range(0, len(active), per_chunk))]
        if self.qmc:
            self.sequence.block(round_index)  # made once, before the threads share it

        if pool is not None and len(chunks) > 1:  # worker processes (engines.RoundPool)
            for ids, rep_means in pool.chunks(points, chunks, receiver, volume_index, round_index, progress, deadline):
                rep_sums[ids] += rep_means
                blocks[ids] += 1
            return

        def work(item):
            idx, ids = item
            if deadline is not None and time.perf_counter() > deadline:
                return
            if progress:
                progress(0)  # hook: lets the caller stop the bake before each chunk
            rep_means = self.chunk_means(points[ids], ids, receiver, volume_index, round_index, idx)
            rep_sums[ids] += rep_means
            blocks[ids] += 1
            if progress:
                progress(len(ids))

        self._for_each(work, chunks)

    def _for_each(self, fn: Callable[[Any], None], items: Sequence[Any]) -> None:
        """fn(item) for every item: on self.threads threads when there are several items, else
        in order here (fn's results are discarded; its exceptions propagate)."""
        if self.threads > 1 and len(items) > 1:
            with ThreadPoolExecutor(self.threads) as pool:
                for _ in pool.map(fn, items):
                    pass
        else:
            for item in items:
                fn(item)

    def chunk_means(self, pts, ids, receiver, volume_index, round_index, idx) -> np.ndarray:
        """Replicate means (len(ids), K, 12) of chunk idx of a round (probes ids at pts), from
        its own streams keyed by (seed, volume, round, chunk)."""
        rng = np.random.default_rng([self.seed, volume_index, round_index, idx])
        self.tracer.salt(self.seed, volume_index, round_index, idx)  # its cut-out / transparency numbers
        u = self.sequence.numbers(ids, volume_index, round_index) if self.qmc else None
        return self._chunk(pts, receiver, rng, u)[0]  # validity comes from the pre-pass

    # -- one chunk of probes -----------------------------------------------------------------
    def _chunk(
        self, pts: np.ndarray, receiver: str, rng: np.random.Generator, u: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Replicate means (V, K, 12: L0 rgb then L1 [channel, axis]) and back-face hit counts (V,)."""
        k, m = self.replicates, self.per_replicate
        v = len(pts)
        if u is None:  # sample numbers: sequence.py (QMC) or independent
            u = rng.random((v * k * m, QMC_DIMS))
        p = np.repeat(pts, k * m, axis=0)
        npaths = len(p)
        c0 = np.zeros((npaths, 3))  # radiance along the primary direction (MIS-weighted)
        w0 = kernels.uniform_sphere(u[:, 0:2])
        # the probe's light samples (see _probe_direct), picked from each probe's own table
        picker = (self.sampler.table(pts, self.lightset), np.repeat(np.arange(v), k * m))
        direct0, direct1, kl = self._probe_direct(pts, p, u, rng, receiver, m, picker)
        backface = np.zeros(npaths, bool)
        self._paths(p, w0, np.full(npaths, INV_4PI), receiver, rng, c0, backface, u, kl, picker)
        # per-probe sums straight from the per-path arrays
        return kernels.replicate_means(c0, w0, direct0, direct1, v, k, m), backface.reshape(v, k * m).sum(axis=1)

    # -- public entry for surface points (the preview's reference renderer) -------------------
    def gather(
        self, origins: np.ndarray, normals: np.ndarray, prims: np.ndarray, u: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """(N, 3) one-sample estimates of E(n)/pi at offset surface points `origins` (bake
        frame) with unit normals: a light sample (MIS against cosine sampling) plus one
        cosine-distributed path with MIS at every vertex.  prims: (N,) scene prim index of each
        point for light linking (-1: every light reaches it); u: (N, 5) numbers in [0, 1)
        (direction 0-1, light pick 2, light sample 3-4)."""
        n = len(origins)
        c = np.zeros((n, 3))
        if not n:
            return c
        prims = np.asarray(prims, np.int64)
        val, _ = self.light_sample(origins, normals, u[:, 2:5], rng, prims)
        c += val / np.pi
        d, pdf = kernels.cosine_hemisphere(np.ascontiguousarray(u[:, 0:2]), normals)
        self._paths(origins, d, pdf, prims, rng, c, np.zeros(n, bool), normals0=normals)
        return c

    def gather_segment(
        self, points: np.ndarray, normals: np.ndarray, prims: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, list]:
        """One gather ray per offset surface point (the radiance cache's gathers): (N, 3)
        estimates of the direct E/pi there (a light sample plus the emitters one cosine-sampled
        segment finds, MIS), and that segment's surface hits as a list of (path ids, offset
        points, normals toward the ray, triangles, albedo)."""
        m = len(points)
        val, _ = self.light_sample(points, normals, None, rng, prims)
        c = val / np.pi
        d, pdf = kernels.cosine_hemisphere(rng.random((m, 2)), normals)
        out: list = []
        self._paths(
            points, d, pdf, prims, rng, c, np.zeros(m, bool), normals0=normals, final0=np.ones(m, bool), surface_out=out
        )
        return c, out

    # -- light sampling at a vertex ------------------------------------------------------------
    def _allowed(self, lidx: np.ndarray, link) -> np.ndarray:
        """(N,) bool: light lidx reaches the receiver (link: a receiver path for all points, or
        (N,) scene prim indices, -1 = no linking)."""
        if self.link_matrix is None:
            return np.ones(len(lidx), bool)
        if isinstance(link, str):
            row = self._receivers.get(link)
            if row is None:
                row = self._receivers[link] = np.array([light.illuminates(link) for light in self.lights], bool)
            return row[lidx]
        prim = np.asarray(link, np.int64)
        return np.where(prim >= 0, self.link_matrix[lidx, np.maximum(prim, 0)], True)

    def _probe_direct(self, pts, p, u, rng, receiver, m, picker):
        """Direct light at the probes pts (V, 3): light samples at the paths' points p (each
        probe's paths in a row, numbers u (N, QMC_DIMS), m paths per replicate) picked from the
        probes' PickTable (picker: table, row per path; several picks per direction sample are
        stratified, see _lattice).  Returns (mean of L w / pdf (N, 3), of L w / pdf x w
        (N, 3, 3)) over the kl samples per direction sample, and kl (the caller scales by
        1/4pi and 1/2pi, and counts kl in its MIS weights).

        Control variate (unbiased for any fixed beta): a light whose unoccluded contribution U
        is known in closed form (PickTable.known: plain spheres seen from outside, points) is
        light-sampled alone (no MIS there) and each of its samples adds value x (V - beta),
        V its visibility, to beta U.  Unoccluded, that is exactly U whatever light was picked;
        where a share v of the known light is visible, beta = v is the variance-optimal
        coefficient for visibility independent of direction, so beta per probe is the visible
        share measured by an independent pilot (_visible_share) and held fixed.  What is left
        to sample is visibility: kl = self.probe_light_samples (PROBE_LIGHT_SAMPLES with many
        lights) where the pilot saw a probe's known lights partly shadowed or the probe has
        other lights, else 1."""
        table, rows = picker
        allowed = self._allowed(np.arange(len(self.lights)), receiver)
        control = table.control(allowed)  # (V, 12)
        kl = self.probe_light_samples
        beta = None
        if np.any(control[:, :3] > 0):
            beta = self._visible_share(pts, table, receiver, rng)  # (V,)
            other = np.any((table.table > 0) & ~table.known & allowed[None, :])
            shadowed = np.any((beta > 0) & (beta < 1))
            if not (other or shadowed):
                kl = 1
        tile = (lambda a: a) if kl == 1 else (lambda a: np.tile(a, (kl,) + (1,) * (a.ndim - 1)))
        val, wi, free, known = self.light_sample(
            tile(p), None, _lattice(u[:, 2:5], kl, m), rng, receiver, kl, (table, tile(rows)), unshadowed=True
        )
        return kernels.probe_direct_sums(
            val, free, wi, known, np.zeros(len(pts)) if beta is None else beta, rows, control, kl
        ) + (kl,)

    def _visible_share(self, pts, table, receiver, rng) -> np.ndarray:
        """(V,) visible share of the known lights (PickTable.known) of each probe pts (V, 3),
        from PILOT_RAYS shadow rays per probe picked by the table (stratified) with their own
        random numbers: sum of visible value / sum of value over the picks that named a known
        light (0 where none did), clipped to [0, 1]."""
        v = table.table.shape[0]
        rows = np.repeat(np.arange(v), PILOT_RAYS)
        u3 = rng.random((len(rows), 3))
        u3[:, 0] = (np.tile(np.arange(PILOT_RAYS), v) + u3[:, 0]) / PILOT_RAYS
        o = pts[rows]
        val, _, free, known = self.light_sample(o, None, u3, rng, receiver, 1, (table, rows), unshadowed=True)
        seen = np.where(known, val.sum(axis=1), 0.0).reshape(v, PILOT_RAYS).sum(axis=1)
        full = np.where(known, free.sum(axis=1), 0.0).reshape(v, PILOT_RAYS).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.clip(np.where(full > 0, seen / np.where(full > 0, full, 1.0), 0.0), 0.0, 1.0)

    def light_sample(self, o, ns, u3, rng, link, count=1, picker=None, unshadowed=False, alone=None):
        """One light sample per point o: picks a light, samples it, weights it by MIS against
        the vertex's direction sampling (uniform sphere where ns is None, else cosine about ns;
        `count` light samples per direction sample at that vertex) and traces the shadow ray.
        picker: (PickTable, row per point) to pick from instead of the light BVH; the table's
        known lights are light-sampled alone (MIS weight 1; PickTable.pmf says ALONE_PMF).
        Returns (Li w / (pick pdf) [x cos at a surface] (N, 3), the sampled unit directions
        (N, 3)); 0 where blocked or invalid.  With `unshadowed`, also the value each sample has
        unoccluded (N, 3) and whether its light is a known one of the picker's table (N,).  alone:
        (N,) bool, vertices that trace no direction sample (light sampling alone: MIS weight 1)."""
        n = len(o)
        out = np.zeros((n, 3))
        if not self.lights or not n:
            return (out, np.zeros((n, 3))) + ((out.copy(), np.zeros(n, bool)) if unshadowed else ())
        if u3 is None:
            u3 = rng.random((n, 3))
        lidx, pick = picker[0].sample(picker[1], u3[:, 0]) if picker else self.sampler.sample(o, u3[:, 0], ns)
        ls = self.lightset.sample(lidx, o, u3[:, 1:3])
        known = picker[0].known[picker[1], lidx] if picker else np.zeros(n, bool)
        free = np.zeros((n, 3)) if unshadowed else None
        hittable = (self.lightset.hittable[lidx] & ~known) if self.mis else np.zeros(n, bool)
        if alone is not None:
            hittable &= ~alone
        idx, scale = kernels.nee_weights(
            _NO_NORMALS if ns is None else ns,
            ls.wi,
            ls.value,
            ls.pdf,
            pick,
            float(count),
            hittable,
            self._allowed(lidx, link),
        )
        if len(idx):
            if unshadowed:
                kernels.put_scaled(free, idx, np.ones(len(idx), bool), ls.value, scale)
            keep = ~self.tracer.occluded_rows(o, ls.wi, ls.dist, idx, self.eps)
            kernels.put_scaled(out, idx, keep, ls.value, scale)
        return (out, ls.wi, free, known) if unshadowed else (out, ls.wi)

    def _paths(
        self,
        p,
        w0,
        pdf0,
        link0,
        rng,
        c0,
        backface,
        u=None,
        count0=1,
        picker0=None,
        normals0=None,
        final0=None,
        surface_out=None,
    ):
        """Trace paths from p along w0 (solid-angle pdf pdf0 per path), adding the radiance
        they bring back to c0[path], MIS-weighted against light sampling at each vertex.
        link0: the receiver of the first vertex (a path, or (N,) prim indices, -1 = all);
        u: the paths' stratified numbers (QMC_DIMS columns) for the first bounces, or None;
        count0: light samples per path taken at the first vertex (its MIS weights count them);
        picker0: the (PickTable, row per path) that picked them, None for the light BVH;
        normals0: the first vertex's normals (a surface) or None (a probe).
        With a cache (self.cache, see with_cache) and probes, a path whose first surface hit has a cached
        cell adds albedo x the cell's indirect there and ends after its next segment (which only
        adds emitters it finds, MIS-weighted against the light sample at the hit); others go on.
        final0: (N,) bool, paths whose first segment is their last (emitters only); with
        surface_out (a list), each such segment's surface hit is appended to it as (path ids,
        offset points, normals toward the ray, triangles, albedo) (cache.py's gather)."""
        sc = self.scene
        probe = normals0 is None and self.max_depth is None and isinstance(link0, str)
        cache = self.cache.for_receiver(link0) if probe and self.cache is not None else None
        final = final0
        o, d, pdf_d = p, w0, pdf0
        pid = np.arange(len(p))
        beta = np.ones((len(p), 3))
        link = link0
        depth = 0
        nl = count0  # light samples per direction sample at the current vertex
        picker = picker0  # how the current vertex picked its lights (None: the BVH)
        nv = normals0  # the current vertex's normal for the BVH (None: a probe)
        while len(pid):
            hits = self.tracer.closest(o, d)
            # area lights crossed before the surface (lights are not geometry: all of them count)
            if not self.light_hits.empty:
                ray, lid, _, le = self.light_hits.along(o, d, hits.t)
                if len(ray):
                    ok = self._allowed(lid, link if isinstance(link, str) else link[ray])
                    ray, lid, le = ray[ok], lid[ok], le[ok]
                    pl = self._pmf(picker, pid, ray, o, lid, nv) * self.lightset.pdf(lid, o[ray], d[ray])
                    w = self._hit_weight(pdf_d[ray], nl * pl)
                    kernels.scatter_add(c0, pid[ray], beta[ray] * le, w)
            miss = np.nonzero(~hits.hit)[0]
            if self.dome_ids and len(miss):
                for di in self.dome_ids:
                    lid = np.full(len(miss), di)
                    ok = self._allowed(lid, link if isinstance(link, str) else link[miss])
                    m = miss[ok]
                    if not len(m):
                        continue
                    dome = self.lights[di]
                    pl = self._pmf(picker, pid, m, o, lid[ok], nv) * dome.pdf(o[m], d[m])
                    w = self._hit_weight(pdf_d[m], nl * pl)
                    c0[pid[m]] += beta[m] * dome.radiance_along(d[m]) * w[:, None]
            if self.tracer.empty:
                break
            # hit point, normal toward the ray, offset origin for the shadow rays and the
            # continuation (both leave along ns); back faces of one-sided meshes are black
            keep, o_next, ns, back = kernels.surface_hits(
                o, d, hits.prim, hits.t, hits.error, self.normals, sc.double_sided
            )
            if depth == 0 and len(back):
                backface[pid[back]] = True
            if not len(keep):
                break
            tri_k = hits.prim[keep]
            em = self.emitter_of[tri_k]
            hit_em = np.nonzero(em >= 0)[0]
            if len(hit_em):  # emissive triangles, MIS vs their sampling
                k = keep[hit_em]
                cos_l = np.abs(np.einsum("ij,ij->i", d[k], self.normals[tri_k[hit_em]]))
                with np.errstate(divide="ignore", invalid="ignore"):
                    pa = np.where(cos_l > 0, self.emit_area_pdf[tri_k[hit_em]] * hits.t[k] ** 2 / cos_l, 0.0)
                pl = self._pmf(picker, pid, k, o, em[hit_em], nv) * pa
                w = self._hit_weight(pdf_d[k], nl * pl)
                c0[pid[k]] += beta[k] * sc.emission_at(tri_k[hit_em], hits.u[k], hits.v[k]) * w[:, None]
            if final is not None:  # last segments end at their surface hit
                done = final[keep]
                if surface_out is not None and done.any():
                    kd = keep[done]
                    surface_out.append(
                        (
                            pid[kd],
                            o_next[done],
                            ns[done],
                            tri_k[done],
                            sc.albedo_at(tri_k[done], hits.u[kd], hits.v[kd]),
                        )
                    )
                go = np.nonzero(~done)[0]
                keep, tri_k, o_next, ns, final = keep[go], tri_k[go], o_next[go], ns[go], None
                if not len(keep):
                    break
            pid, d, beta, tri = pid[keep], d[keep], beta[keep], tri_k
            nl, picker = 1, None
            albedo = sc.albedo_at(tri, hits.u[keep], hits.v[keep])
            o = o_next
            link = sc.prim_of[tri]
            qd = QMC_PER_VERTEX * (1 + depth) if (u is not None and depth < QMC_BOUNCES) else None
            alone = None
            if cache is not None and depth == 0:  # the indirect at the first hit from the cache
                cell = cache.lookup(o, ns, self.tracer)  # the cell whose part this point sees
                final = cell >= 0
                cache.count(int(final.sum()), int(len(final) - final.sum()))
                cache.add_to(c0, pid, beta, albedo, cell, self.per_replicate, self.replicates)  # replicate r: solve r
                if self.nee_alone:  # those paths end here: light sampling alone
                    alone = final
            self._surface_nee(
                o, ns, link, beta * albedo / np.pi, pid, rng, c0, u[pid, qd : qd + 3] if qd else None, alone
            )
            if alone is not None:
                go = np.nonzero(~alone)[0]
                pid, o, beta, ns, link, albedo, final = pid[go], o[go], beta[go], ns[go], link[go], albedo[go], None
                if not len(pid):
                    break
            depth += 1
            if self.max_depth is not None and depth >= self.max_depth:
                break
            rr = depth >= RR_START
            a, beta = kernels.roulette(beta, albedo, rr, rng.random(len(pid)) if rr else _NO_NUMBERS)
            pid, o, beta, ns, link = pid[a], o[a], beta[a], ns[a], link[a]
            if final is not None:
                final = final[a]
            nv = ns
            ud = u[pid, qd + 3 : qd + 5] if qd else rng.random((len(a), 2))
            d, pdf_d = kernels.cosine_hemisphere(ud, ns)

    def _hit_weight(self, pdf_dir: np.ndarray, pdf_light: np.ndarray) -> np.ndarray:
        """Weight of radiance a ray finds on an emitter: the power heuristic of the direction's
        pdf against the light sampling's (both per steradian; count included), or without MIS
        1 where light sampling cannot produce that direction and 0 where it can."""
        if self.mis:
            return sampling.power_heuristic(pdf_dir, pdf_light)
        return (np.asarray(pdf_light) <= 0).astype(np.float64)

    def _pmf(self, picker, pid, rows, o, lid, nv):
        """Pick probability of lights lid at the vertices o[rows] (normals nv[rows] or None)
        of paths pid[rows]."""
        if picker is None:
            return self.sampler.pmf(o[rows], lid, None if nv is None else nv[rows])
        return picker[0].pmf(picker[1][pid[rows]], lid)

    def _surface_nee(self, origin, ns, prims, f, pid, rng, c0, u=None, alone=None):
        """Light sampling from offset diffuse points (normals ns, scene prims for linking),
        f = beta * albedo / pi; u: (n, 3) stratified numbers (pick, sample) or None; alone:
        (n,) bool, points whose paths end here (their samples take MIS weight 1)."""
        if not self.lights or not len(origin):
            return
        val, _ = self.light_sample(origin, ns, u, rng, prims, alone=alone)
        c0[pid] += f * val


def _lattice(u: np.ndarray, k: int, strata: int = 1) -> np.ndarray:
    """(k N, D) copies of u (N, D), each as uniform as u.  Column 0 (the light pick): copy j
    moves each number by j / k of its 1/strata cell, modulo the cell, so where u's column 0 is
    stratified over `strata` cells (a Sobol set of that many points) the k N numbers are
    stratified over k x strata cells; the other columns are shifted by j times a rank-1
    lattice step modulo 1, which spreads the k copies of one point apart."""
    if k == 1:
        return u
    return kernels.lattice(u, k, strata)
