"""The unit of work of a bake and its deterministic random streams.

A volume's voxels (flat index i + Rx (j + Ry k), x fastest) are cut into *blocks* of
B = max(1, PATHS_PER_CHUNK // samples) consecutive voxels: one block is one chunk of the
integrator (about PATHS_PER_CHUNK paths).  A block is always integrated alone, by
`ProbeIntegrator.run` on exactly its voxels, with its own stream key

    block_key(volume_key(volume prim path), block index)

which seeds both the per-voxel Sobol digital shifts (sequence.py, keyed by the voxel's index
inside its block) and the generator of the block's Russian roulette and deep-bounce numbers.
So every voxel's numbers depend only on the seed, the volume's prim path, the voxel's index and
the sample count: not on the stage order of the volumes, on how blocks are grouped into work
units, on the order units run in, on threads or on machines.  Voxel centres are computed per
block with elementwise arithmetic (no BLAS), so they are bit-identical everywhere too.

A *work unit* is a run of whole blocks of one volume (about UNIT_PATHS paths), the thing a
scheduler hands out.  Adaptive bakes (target_error / time_budget) need the volume's mean L0 and
3x3x3 neighbourhoods across rounds, so there one unit is a whole volume, run by the
integrator's own adaptive loop with the volume's key (deterministic for target_error, not for
time_budget, which stops on the clock).
"""
from __future__ import annotations

import hashlib
import multiprocessing
import signal
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Callable

import numpy as np

from usdlightvol.transport import integrator as integrate
from usdlightvol.transport.integrator import ProbeIntegrator, ProbeResult
from usdlightvol.usd.volumes import LightVolume, voxel_centres

UNIT_PATHS = 1 << 22          # paths per work unit (64 blocks of PATHS_PER_CHUNK)
_KEY_MASK = (1 << 63) - 1
# bytes of results held per voxel while a bake runs: L0 3 + L1 9 + their standard errors 12,
# inside fraction 1 and sample count 1, all 8-byte
RESULT_BYTES_PER_VOXEL = 8 * (3 + 9 + 3 + 9 + 1 + 1)


def volume_key(path: str) -> int:
    """A 63-bit stream key of a volume from its prim path (stable across stages and runs)."""
    return int.from_bytes(hashlib.blake2b(path.encode(), digest_size=8, person=b"usdlvvol").digest(),
                          "little") & _KEY_MASK


def block_key(vkey: int, block: int) -> int:
    """A 63-bit stream key of one block of a volume."""
    data = int(vkey).to_bytes(8, "little") + int(block).to_bytes(8, "little")
    return int.from_bytes(hashlib.blake2b(data, digest_size=8, person=b"usdlvblk").digest(), "little") & _KEY_MASK


def block_voxels(samples: int) -> int:
    """Voxels per block for `samples` direction samples per voxel (one integrator chunk)."""
    return max(1, integrate.PATHS_PER_CHUNK // max(1, int(samples)))


@dataclass(frozen=True)
class WorkUnit:
    """Voxels [start, stop) of one volume (whole blocks), or the whole volume when adaptive."""
    volume: str                 # prim path
    start: int
    stop: int
    adaptive: bool = False


@dataclass
class UnitResult:
    """The results of one work unit, for voxels [start, stop) of its volume."""
    volume: str
    start: int
    stop: int
    L0: np.ndarray              # (n, 3)
    L1: np.ndarray              # (n, 3, 3)
    se_L0: np.ndarray           # (n, 3)
    se_L1: np.ndarray           # (n, 3, 3)
    backface: np.ndarray        # (n,) inside fraction
    samples: np.ndarray         # (n,) int64
    baked: int                  # voxels sampled (not skipped as inside geometry)
    rays: int                   # rays traced for it
    seconds: float              # wall seconds of the unit
    rounds: int = 1
    target_error: float | None = None
    over_target: int = 0
    scene_hash: str = ""        # the content hash of the scene that traced it (distributed check)


def plan_units(volumes: list[LightVolume], samples: int, adaptive: bool,
               unit_paths: int = UNIT_PATHS) -> list[WorkUnit]:
    """The work units of the volumes to bake, in stage order."""
    units: list[WorkUnit] = []
    b = block_voxels(samples)
    per_unit = b * max(1, unit_paths // (b * max(1, int(samples))))
    for vol in volumes:
        n = vol.voxel_count
        if adaptive:
            units.append(WorkUnit(vol.path, 0, n, True))
            continue
        units.extend(WorkUnit(vol.path, s, min(n, s + per_unit)) for s in range(0, n, per_unit))
    return units



def run_unit(integ: ProbeIntegrator, vol: LightVolume, origin: np.ndarray, unit: WorkUnit, threads: int = 1,
             progress: Callable[[int], None] | None = None, target_error: float | None = None,
             deadline: float | None = None, max_samples: int | None = None) -> UnitResult:
    """Integrate one work unit: its blocks (any order, `threads` at a time), or the whole
    volume's adaptive loop.  `progress` is the integrator's tick (may raise to stop)."""
    t0 = time.perf_counter()
    rays0 = integ.tracer.rays
    vkey = volume_key(vol.path)
    if unit.adaptive:
        pts = voxel_centres(vol, 0, vol.voxel_count, origin)
        res = integ.run(pts, vol.path, vkey, progress, target_error=target_error, deadline=deadline,
                        max_samples=max_samples, resolution=tuple(vol.resolution))
        return _unit_result(unit, res, integ.tracer.rays - rays0, time.perf_counter() - t0, res.baked)
    n = unit.stop - unit.start
    out = _empty(unit, n)
    b = block_voxels(integ.samples)
    baked = [0]
    lock = threading.Lock()

    def block(first: int) -> None:
        last = min(first + b, vol.voxel_count)
        pts = voxel_centres(vol, first, last, origin)
        res = integ.run(pts, vol.path, block_key(vkey, first // b), progress)
        s = slice(first - unit.start, last - unit.start)
        out.L0[s], out.L1[s], out.se_L0[s], out.se_L1[s] = res.L0, res.L1, res.se_L0, res.se_L1
        out.backface[s], out.samples[s] = res.backface, res.samples
        with lock:
            baked[0] += res.baked

    firsts = range(unit.start, unit.stop, b)
    if threads > 1 and len(firsts) > 1:
        with ThreadPoolExecutor(min(threads, len(firsts))) as pool:
            for _ in pool.map(block, firsts):
                pass
    else:
        for f in firsts:
            block(f)
    out.baked = baked[0]
    out.rays = integ.tracer.rays - rays0
    out.seconds = time.perf_counter() - t0
    return out


def _empty(unit: WorkUnit, n: int) -> UnitResult:
    return UnitResult(unit.volume, unit.start, unit.stop, np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3)),
                      np.zeros((n, 3, 3)), np.zeros(n), np.zeros(n, np.int64), 0, 0, 0.0)


def _unit_result(unit: WorkUnit, res: ProbeResult, rays: int, seconds: float, baked: int) -> UnitResult:
    return UnitResult(unit.volume, unit.start, unit.stop, res.L0, res.L1, res.se_L0, res.se_L1, res.backface,
                      res.samples, baked, rays, seconds, res.rounds, res.target_error, res.over_target)


class VolumeAssembly:
    """A volume's results filled in as its units arrive (any order): the only per-voxel memory
    a bake holds (RESULT_BYTES_PER_VOXEL per voxel)."""

    def __init__(self, vol: LightVolume):
        self.vol = vol
        n = vol.voxel_count
        self.res = ProbeResult(np.zeros((n, 3)), np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3, 3)),
                               np.zeros(n), np.zeros(n, np.int64))
        self.rays = 0
        self.seconds = 0.0
        self.missing = n

    def add(self, u: UnitResult) -> None:
        """Copy a unit's results into place."""
        s = slice(u.start, u.stop)
        r = self.res
        r.L0[s], r.L1[s], r.se_L0[s], r.se_L1[s] = u.L0, u.L1, u.se_L0, u.se_L1
        r.backface[s], r.samples[s] = u.backface, u.samples
        r.baked += u.baked
        r.rounds = max(r.rounds, u.rounds)
        r.target_error = u.target_error
        r.over_target += u.over_target
        self.rays += u.rays
        self.seconds += u.seconds
        self.missing -= u.stop - u.start

    @property
    def done(self) -> bool:
        return self.missing <= 0


# -- worker processes ------------------------------------------------------------------------
# Python threads share one interpreter lock: between Embree calls (which release it) the
# integrator's numpy code holds it, so threads alone do not fill two cores.  ProcessEngine runs
# work units in processes forked after the scene, the Embree BVH and the integrator exist (the
# children share them copy-on-write); each unit's results are the same whichever process runs
# it (see the module notes), so the bake is bit-identical to one in a single thread.
UNITS_PER_WORKER = 4          # units per process at least, so that the last ones balance
MIN_PROCESS_PATHS = 1 << 18   # below this many paths a bake stays in this process (forking costs more)
_FORKED: tuple | None = None  # (integrator, volumes, origin, adaptive arguments) seen by the children


def can_fork() -> bool:
    """True where worker processes are forked: Linux (macOS's system libraries are not safe to
    use after fork(), Windows has none)."""
    return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()


def use_round_pool(workers: int, volumes: list[LightVolume], samples: int, adaptive: bool) -> bool:
    """Whether an adaptive local bake of one volume runs its rounds' chunks on a RoundPool."""
    paths = sum(v.voxel_count for v in volumes) * max(1, int(samples))
    return workers > 1 and can_fork() and paths >= MIN_PROCESS_PATHS and adaptive and len(volumes) == 1


def use_processes(workers: int, volumes: list[LightVolume], samples: int, adaptive: bool) -> bool:
    """Whether a local bake runs on ProcessEngine: several workers, room to fork, enough work,
    and for adaptive bakes (one unit per volume) more than one volume."""
    paths = sum(v.voxel_count for v in volumes) * max(1, int(samples))
    return (workers > 1 and can_fork() and paths >= MIN_PROCESS_PATHS
            and (not adaptive or len(volumes) > 1))


def _prepare(integ: ProbeIntegrator) -> None:
    """Make, once and before the fork, what the integrator would otherwise make lazily in every
    child: the Embree BVH (committed on the first query) and the closed-prim test."""
    if not integ.tracer.empty:
        integ.tracer.closest(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
        _ = integ.closed


def _quiet_child() -> None:
    """Signals in a worker: Ctrl-C is the parent's to handle, and SIGTERM (how the parent ends
    its workers) ends it at once, not through a handler inherited from the parent (the CLI's)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _child_start() -> None:
    _quiet_child()
    _FORKED[0].threads = 1                            # one process, one thread


def _lookups(integ: ProbeIntegrator) -> tuple[int, int]:
    """The radiance cache's (found, missed) lookup counters so far ((0, 0) without a cache)."""
    return tuple(integ.cache.stats.lookups) if integ.cache is not None else (0, 0)


def _count_lookups(integ: ProbeIntegrator, before: tuple[int, int], after: tuple[int, int]) -> None:
    """Add a child process's lookups (after - before) to this process's cache counters."""
    if integ.cache is not None:
        integ.cache.count(after[0] - before[0], after[1] - before[1])


def _child_unit(unit: WorkUnit) -> tuple[UnitResult, tuple[int, int], tuple[int, int]]:
    """One unit in a child: its result and the cache's lookup counters before and after."""
    integ, volumes, origin, adaptive = _FORKED
    before = _lookups(integ)
    if unit.adaptive:
        res = run_unit(integ, volumes[unit.volume], origin, unit, 1, None, **adaptive)
    else:
        res = run_unit(integ, volumes[unit.volume], origin, unit, 1)
    return res, before, _lookups(integ)


class ProcessEngine:
    """Work units on `workers` processes forked from this one (engine interface of
    distributed.LocalEngine: trace, unit_paths, close)."""

    def __init__(self, integ: ProbeIntegrator, origin: np.ndarray, workers: int):
        self.integ, self.origin, self.workers = integ, np.asarray(origin, np.float64), max(1, int(workers))

    def unit_paths(self, total_paths: int) -> int:
        """Paths per unit: about UNITS_PER_WORKER units per process, at most UNIT_PATHS."""
        per = total_paths // (UNITS_PER_WORKER * self.workers)
        return int(min(UNIT_PATHS, max(integrate.PATHS_PER_CHUNK, per)))

    def trace(self, units: list[WorkUnit], volumes: dict, tick: Callable[[int], None], **adaptive
              ) -> dict[str, "VolumeAssembly"]:
        """Run the units; tick(n) after each (it may raise to stop: the processes are ended)."""
        global _FORKED
        out = {p: VolumeAssembly(v) for p, v in volumes.items()}
        tracer = self.integ.tracer
        _prepare(self.integ)
        _FORKED = (self.integ, volumes, self.origin, adaptive)
        try:
            with warnings.catch_warnings():     # Python >= 3.12 warns of fork() beside threads: the children
                warnings.simplefilter("ignore", DeprecationWarning)   # only trace (no locks of other threads)
                pool = multiprocessing.get_context("fork").Pool(min(self.workers, len(units)), _child_start)
            with pool:
                pending = [(u, pool.apply_async(_child_unit, (u,))) for u in units]
                while pending:
                    tick(0)
                    pending[0][1].wait(0.05)
                    left = []
                    for u, job in pending:
                        if job.ready():
                            res, before, after = job.get()
                            out[u.volume].add(res)
                            tracer._count(res.rays)
                            _count_lookups(self.integ, before, after)
                            tick(u.stop - u.start)
                        else:
                            left.append((u, job))
                    pending = left
        finally:
            _FORKED = None
        return out

    def close(self) -> None:
        pass


_ROUND_INTEG: ProbeIntegrator | None = None     # the integrator RoundPool's children see


def _round_start() -> None:
    _quiet_child()


def _round_chunk(pts, ids, receiver, volume_index, round_index, idx, deadline):
    integ = _ROUND_INTEG
    if deadline is not None and time.perf_counter() > deadline:
        return None, 0, (0, 0), (0, 0)
    rays0 = integ.tracer.rays
    before = _lookups(integ)
    means = integ.chunk_means(pts, ids, receiver, volume_index, round_index, idx)
    return means, integ.tracer.rays - rays0, before, _lookups(integ)


class RoundPool:
    """The chunks of an adaptive bake's rounds (one volume: one work unit) on `workers`
    processes forked from this one; set as ProbeIntegrator.pool.  Each chunk's numbers come
    from its own keys, so the results are those of the integrator's threads, bit for bit."""

    def __init__(self, integ: ProbeIntegrator, workers: int):
        global _ROUND_INTEG
        self.integ = integ
        _prepare(integ)
        _ROUND_INTEG = integ
        try:
            with warnings.catch_warnings():  # Python >= 3.12 warns of fork() beside threads (see ProcessEngine)
                warnings.simplefilter("ignore", DeprecationWarning)
                self._pool = multiprocessing.get_context("fork").Pool(max(1, int(workers)), _round_start)
        finally:
            _ROUND_INTEG = None

    def chunks(self, points, chunks, receiver, volume_index, round_index, progress, deadline):
        """Yield (ids, replicate means) per chunk (idx, ids) in order; progress(0) while waiting
        and progress(len(ids)) after each (it may raise to stop)."""
        jobs = [(ids, self._pool.apply_async(_round_chunk, (points[ids], ids, receiver, volume_index, round_index,
                                                             idx, deadline))) for idx, ids in chunks]
        for ids, job in jobs:
            while not job.ready():
                if progress:
                    progress(0)
                job.wait(0.05)
            means, rays, before, after = job.get()
            self.integ.tracer._count(rays)
            _count_lookups(self.integ, before, after)
            if means is None:
                continue
            yield ids, means
            if progress:
                progress(len(ids))

    def close(self) -> None:
        self._pool.terminate()
        self._pool.join()
