"""Light transport at probe points, projected to L1 SH (see sh.py for the convention).

Per probe: S directions w uniform on the sphere (scrambled Sobol sequences, see sequence.py)
each start a path; radiance found along w adds L(w) to L0 and 2 L(w) w to L1 (pdf 1/4pi).
UsdLux lights are not geometry, so they are reached only by next-event estimation: at the
probe itself (one light sample per direction sample, per light) and at every diffuse bounce.
Emissive meshes are reached by the rays that hit them.  Diffuse inter-reflection continues
with cosine sampling and Russian roulette after the second bounce (unbiased, unbounded depth).
Monte Carlo sums are float64.  Results are deterministic for a seed: every chunk of probes
draws from its own generator seeded by (seed, volume, round, chunk).  Standard errors come from
the spread of independent replicates (see ProbeIntegrator).
"""
from __future__ import annotations

import functools
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from . import sampling, stopping, validity
from .scene import Scene
from .sequence import ProbeSequence
from .trace import Tracer, offset_along

INV_4PI = 1.0 / (4.0 * np.pi)
INV_2PI = 1.0 / (2.0 * np.pi)
RR_START = 2          # bounces before Russian roulette may end a path
PATHS_PER_CHUNK = 1 << 16
# Sobol dimensions: primary direction (0-1), light sample at the probe (2-3), then per bounce b
# (b < QMC_BOUNCES) the light sample at its hit (4+4b, 5+4b) and the next direction (6+4b,
# 7+4b); deeper vertices use independent numbers.
QMC_BOUNCES = 2
QMC_DIMS = 4 + 4 * QMC_BOUNCES
# Validity comes from a pre-pass of PREPASS_RAYS directions per probe (validity.py tells closed
# prims' back faces from open cards'); probes clearly inside geometry are not baked (they are
# filled from valid neighbours): those whose inside fraction is at least SKIP_INSIDE_FRACTION
# (well above the validity threshold, so borderline probes are baked).
PREPASS_RAYS = 128
SKIP_INSIDE_FRACTION = 0.5


@dataclass
class ProbeResult:
    """Per probe: estimates, their standard errors, validity data and sample counts."""
    L0: np.ndarray          # (N, 3) mean radiance
    L1: np.ndarray          # (N, 3, 3) per channel vector
    se_L0: np.ndarray       # (N, 3) standard error of L0 (from independent replicates)
    se_L1: np.ndarray       # (N, 3, 3) standard error of L1
    backface: np.ndarray    # (N,) inside fraction from the validity pre-pass (validity.inside_fraction)
    samples: np.ndarray     # (N,) direction samples taken per probe
    rounds: int = 1
    target_error: float | None = None   # the adaptive target (relative to the volume's mean L0), if any
    over_target: int = 0    # baked probes that ended without a verified target: pooled error above it, or zero spread
    baked: int = 0          # probes sampled (not skipped as inside geometry)

    @property
    def missed_fraction(self) -> float:
        """Fraction of the baked probes that ended without a verified target (0 without one)."""
        return self.over_target / self.baked if self.baked else 0.0

    def error(self, scale: float | None = None) -> np.ndarray:
        """(N,) per-probe error: max(RMS se of L0 over rgb, RMS se of L1 over rgb and axes),
        relative to `scale` (default: the mean L0 over probes and channels)."""
        scale = float(np.mean(self.L0)) if scale is None else scale
        e = np.maximum(np.sqrt(np.mean(self.se_L0 ** 2, axis=1)), np.sqrt(np.mean(self.se_L1 ** 2, axis=(1, 2))))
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
        return (float(np.sqrt(np.mean(self.se_L0[sel] ** 2)) / m),
                float(np.sqrt(np.mean(self.se_L1[sel] ** 2)) / m))


class ProbeIntegrator:
    """Bakes probes.  `samples` is the number of direction samples per probe and per round,
    split into REPLICATES independently randomised Sobol sets whose spread gives an honest
    standard error (randomised QMC converges faster than the per-sample variance says)."""

    REPLICATES = 8

    def __init__(self, scene: Scene, tracer: Tracer, samples: int, seed: int = 0,
                 threads: int | None = None, max_depth: int | None = None, qmc: bool = True):
        self.scene = scene
        self.tracer = tracer
        self.replicates = min(self.REPLICATES, max(1, int(samples)))
        self.per_replicate = max(1, int(np.ceil(int(samples) / self.replicates)))
        self.samples = self.per_replicate * self.replicates
        self.seed = int(seed)
        self.threads = threads or os.cpu_count() or 1
        self.max_depth = max_depth
        self.qmc = qmc
        self.normals = scene.normals() if len(scene.triangles) else np.zeros((0, 3))
        self.sequence = ProbeSequence(self.replicates, self.per_replicate, QMC_DIMS, self.seed)
        self.eps = tracer.epsilon
        self.dome = scene.dome
        self.lights = scene.sampled_lights
        # per light: bool over scene prims it illuminates (None = all)
        paths = scene.link_paths or scene.prim_paths
        self.light_prims = [None if light.link is None else np.array([light.illuminates(p) for p in paths], bool)
                            for light in self.lights]
        self.dome_prims = [None if dome.link is None else np.array([dome.illuminates(p) for p in paths], bool)
                           for dome in self.dome]

    # -- public ----------------------------------------------------------------------------
    def run(self, points: np.ndarray, receiver: str, volume_index: int = 0,
            progress: Callable[[int], None] | None = None, target_error: float | None = None,
            deadline: float | None = None, max_samples: int | None = None,
            resolution: tuple[int, int, int] | None = None) -> ProbeResult:
        """Bake probes at points (N, 3) in the bake frame; receiver = the volume prim path.

        One round of `samples` per probe; with target_error, further rounds go only to probes
        that stopping.may_stop does not release (error relative to the volume's mean L0, pooled
        over the 3x3x3 neighbourhood when `resolution` (rx, ry, rz) says the points are that
        grid in x-fastest order), until max_samples per probe.  Each round continues every
        probe's low-discrepancy sequence (sequence.py).  `deadline` (time.perf_counter() value)
        stops early with the best estimate so far (the first round always completes).  The
        result counts the probes left above the target (ProbeResult.over_target)."""
        n = len(points)
        rep_sums = np.zeros((n, self.replicates, 12))   # per probe and replicate: sum of round means
        blocks = np.zeros(n, np.int64)                  # rounds taken per probe
        inside = self.backface_fraction(points) if len(self.scene.triangles) else np.zeros(n)
        skipped = inside >= SKIP_INSIDE_FRACTION
        active = np.nonzero(~skipped)[0]
        rounds = 0
        result = self._result(rep_sums, blocks, inside, 0)
        own = pooled = np.zeros(n)
        while len(active):
            self._round(points, active, receiver, volume_index, rounds, rep_sums, blocks, progress,
                        deadline if rounds else None)
            rounds += 1
            result = self._result(rep_sums, blocks, inside, rounds)
            if target_error is None:
                break
            own = result.error()
            pooled = stopping.pooled_error(own, ~skipped, resolution)
            if deadline is not None and time.perf_counter() > deadline:
                break
            more = ~stopping.may_stop(own, pooled, blocks, target_error) & ~skipped
            if max_samples is not None:
                more &= result.samples + self.samples <= max_samples
            active = np.nonzero(more)[0]
        result.baked = int((~skipped).sum())
        if target_error is not None:
            result.target_error = float(target_error)
            met = (own > 0) & (pooled <= target_error)           # zero spread: the error is unknown
            result.over_target = int((~met & ~skipped).sum())
        return result

    @functools.cached_property
    def closed(self) -> np.ndarray:
        """(T,) bool: the triangle's prim is closed (validity.closed_triangles), made on first use."""
        return validity.closed_triangles(self.scene.vertices, self.scene.triangles, self.scene.prim_of)

    def backface_fraction(self, points: np.ndarray) -> np.ndarray:
        """(N,) validity.inside_fraction of PREPASS_RAYS uniform directions (a fixed Sobol set)
        per probe: first hits on back faces of closed single-sided prims, or on any
        single-sided back faces where they surround the probe (closest hits only)."""
        dirs = sampling.uniform_sphere(sampling.sobol_table(PREPASS_RAYS, 2, self.seed + 1))
        out = np.zeros(len(points))
        step = max(1, PATHS_PER_CHUNK // PREPASS_RAYS)
        shut = self.closed

        def work(s):
            p = np.repeat(points[s:s + step], PREPASS_RAYS, axis=0)
            d = np.tile(dirs, (len(p) // PREPASS_RAYS, 1))
            h = self.tracer.closest(p, d)
            tri = np.where(h.hit, h.prim, 0)
            back = h.hit & (np.einsum("ij,ij->i", self.normals[tri], d) > 0) & ~self.scene.double_sided[tri]
            closed = (back & shut[tri]).reshape(-1, PREPASS_RAYS).mean(axis=1)
            opened = (back & ~shut[tri]).reshape(-1, PREPASS_RAYS).mean(axis=1)
            out[s:s + step] = validity.inside_fraction(closed, opened)

        starts = range(0, len(points), step)
        if self.threads > 1 and len(starts) > 1:
            with ThreadPoolExecutor(self.threads) as pool:
                for _ in pool.map(work, starts):
                    pass
        else:
            for s in starts:
                work(s)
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
        return ProbeResult(mean[:, :3].copy(), mean[:, 3:].reshape(n, 3, 3).copy(), se[:, :3].copy(),
                           se[:, 3:].reshape(n, 3, 3).copy(), inside.copy(), samples.astype(np.int64), rounds)

    def _round(self, points, active, receiver, volume_index, round_index, rep_sums, blocks, progress, deadline):
        per_chunk = max(1, PATHS_PER_CHUNK // self.samples)
        chunks = [(i, active[s:s + per_chunk]) for i, s in enumerate(range(0, len(active), per_chunk))]
        if self.qmc:
            self.sequence.block(round_index)         # made once, before the threads share it

        def work(item):
            idx, ids = item
            if deadline is not None and time.perf_counter() > deadline:
                return
            rng = np.random.default_rng([self.seed, volume_index, round_index, idx])
            u = self.sequence.numbers(ids, volume_index, round_index) if self.qmc else None
            rep_means, _ = self._chunk(points[ids], receiver, rng, u)    # validity comes from the pre-pass
            rep_sums[ids] += rep_means
            blocks[ids] += 1
            if progress:
                progress(len(ids))

        if self.threads > 1 and len(chunks) > 1:
            with ThreadPoolExecutor(self.threads) as pool:
                for _ in pool.map(work, chunks):
                    pass
        else:
            for c in chunks:
                work(c)

    # -- one chunk of probes -----------------------------------------------------------------
    def _chunk(self, pts: np.ndarray, receiver: str, rng: np.random.Generator,
               u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Replicate means (V, K, 12: L0 rgb then L1 [channel, axis]) and back-face hit counts (V,)."""
        k, m = self.replicates, self.per_replicate
        v = len(pts)
        if u is None:                       # sample numbers: sequence.py (QMC) or independent
            u = rng.random((v * k * m, QMC_DIMS))
        p = np.repeat(pts, k * m, axis=0)
        npaths = len(p)
        c0 = np.zeros((npaths, 3))          # radiance along the primary direction
        direct0 = np.zeros((npaths, 3))     # probe next-event estimates (own directions)
        direct1 = np.zeros((npaths, 3, 3))
        for light in self.lights:
            if not light.illuminates(receiver):
                continue
            ls = light.sample(p, u[:, 2:4])
            live = np.any(ls.value > 0, axis=1)
            if not live.any():
                continue
            idx = np.nonzero(live)[0]
            blocked = self.tracer.occluded(p[idx], ls.wi[idx], ls.dist[idx] - self.eps)
            idx = idx[~blocked]
            val = ls.value[idx]
            direct0[idx] += val * INV_4PI
            direct1[idx] += val[:, :, None] * ls.wi[idx][:, None, :] * INV_2PI
        w0 = sampling.uniform_sphere(u[:, 0:2])
        backface = np.zeros(npaths, bool)
        self._paths(p, w0, receiver, rng, c0, backface, u)
        est = np.empty((npaths, 12))
        est[:, :3] = c0 + direct0
        est[:, 3:] = (2.0 * c0[:, :, None] * w0[:, None, :] + direct1).reshape(npaths, 9)
        return est.reshape(v, k, m, 12).mean(axis=2), backface.reshape(v, k * m).sum(axis=1)

    def _paths(self, p, w0, receiver, rng, c0, backface, u=None):
        """Trace paths from p along w0, adding radiance found along w0 to c0[path].  u: the
        paths' stratified numbers (QMC_DIMS columns) for the first hit, or None."""
        sc = self.scene
        emissive = bool(np.any(sc.emission > 0))
        o, d = p, w0
        pid = np.arange(len(p))
        beta = np.ones((len(p), 3))
        last_tri = np.zeros(len(p), np.int64)       # the surface each path last bounced off
        depth = 0
        while len(pid):
            hits = self.tracer.closest(o, d)
            if self.dome:
                miss = ~hits.hit
                if miss.any():
                    for dome, mask in zip(self.dome, self.dome_prims):
                        if depth == 0 and not dome.illuminates(receiver):
                            continue
                        w = beta[miss]
                        if depth > 0 and mask is not None:       # linked to the surface it lights
                            w = w * mask[self.scene.prim_of[last_tri[miss]]][:, None]
                        c0[pid[miss]] += w * dome.radiance_along(d[miss])
            if self.tracer.empty:
                break
            tri = np.where(hits.hit, hits.prim, 0)
            ng = self.normals[tri]
            front = np.einsum("ij,ij->i", ng, d) < 0
            two = sc.double_sided[tri]
            if depth == 0:
                backface[pid[hits.hit & ~front & ~two]] = True
            keep = np.nonzero(hits.hit & (front | two))[0]   # back faces of one-sided meshes are black
            if not len(keep):
                break
            pid, d, beta, tri, ng, front = pid[keep], d[keep], beta[keep], tri[keep], ng[keep], front[keep]
            x = o[keep] + d * hits.t[keep][:, None]
            if emissive:
                c0[pid] += beta * sc.emission[tri]
            ns = np.where(front[:, None], ng, -ng)
            albedo = sc.albedo[tri]
            # one offset origin serves the shadow rays and the continuation (both leave along ns)
            o = offset_along(x, ns, self.eps)
            qd = 4 + 4 * depth if (u is not None and depth < QMC_BOUNCES) else None
            self._surface_nee(o, ns, tri, beta * albedo / np.pi, pid, rng, c0, u[pid, qd:qd + 2] if qd else None)
            depth += 1
            if self.max_depth is not None and depth >= self.max_depth:
                break
            beta = beta * albedo
            m = beta.max(axis=1)
            alive = m > 0
            if depth >= RR_START:
                q = np.maximum(0.0, 1.0 - m)
                alive &= rng.random(len(pid)) >= q
                beta = beta / np.where(q < 1.0, 1.0 - q, 1.0)[:, None]
            a = np.nonzero(alive)[0]
            pid, o, beta, ns, last_tri = pid[a], o[a], beta[a], ns[a], tri[a]
            d = sampling.cosine_hemisphere(u[pid, qd + 2:qd + 4] if qd else rng.random((len(a), 2)), ns)

    def _surface_nee(self, origin, ns, tri, f, pid, rng, c0, u=None):
        """Next-event estimation from offset diffuse points (normals ns), f = beta * albedo / pi;
        u: (n, 2) stratified numbers for the light samples, or None for independent ones."""
        if not self.lights or not len(origin):
            return
        prim = self.scene.prim_of[tri] if any(m is not None for m in self.light_prims) else None
        for light, mask in zip(self.lights, self.light_prims):
            ls = light.sample(origin, u if u is not None else rng.random((len(origin), 2)))
            cos = np.einsum("ij,ij->i", ns, ls.wi)
            live = (cos > 0) & np.any(ls.value > 0, axis=1)
            if mask is not None:
                live &= mask[prim]
            idx = np.nonzero(live)[0]
            if not len(idx):
                continue
            blocked = self.tracer.occluded(origin[idx], ls.wi[idx], ls.dist[idx] - self.eps)
            idx = idx[~blocked]
            c0[pid[idx]] += f[idx] * ls.value[idx] * cos[idx, None]
