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
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

from usdlightvol.transport import integrator as integrate
from usdlightvol.transport.integrator import ChunkRunner, ProbeIntegrator, ProbeResult
from usdlightvol.usd.volumes import LightVolume, voxel_centres

UNIT_PATHS = 1 << 22  # paths per work unit (64 blocks of PATHS_PER_CHUNK)
_KEY_MASK = (1 << 63) - 1
# bytes of results held per voxel while a bake runs: L0 3 + L1 9 + their standard errors 12,
# inside fraction 1 and sample count 1, all 8-byte
RESULT_BYTES_PER_VOXEL = 8 * (3 + 9 + 3 + 9 + 1 + 1)


def volume_key(path: str) -> int:
    """A 63-bit stream key of a volume from its prim path (stable across stages and runs)."""
    return (
        int.from_bytes(hashlib.blake2b(path.encode(), digest_size=8, person=b"usdlvvol").digest(), "little") & _KEY_MASK
    )


def block_key(vkey: int, block: int) -> int:
    """A 63-bit stream key of one block of a volume."""
    data = int(vkey).to_bytes(8, "little") + int(block).to_bytes(8, "little")
    return int.from_bytes(hashlib.blake2b(data, digest_size=8, person=b"usdlvblk").digest(), "little") & _KEY_MASK


def block_voxels(samples: int) -> int:
    """Voxels per block for `samples` direction samples per voxel (one integrator chunk)."""
    return max(1, integrate.PATHS_PER_CHUNK // max(1, int(samples)))


class Stopping(TypedDict, total=False):
    """The stopping rule of an adaptive unit: run_unit's keyword arguments, as engines pass them."""

    target_error: float | None  # relative standard error to reach (None: a fixed count)
    deadline: float | None  # time.perf_counter() seconds to stop at (None: no time budget)
    max_samples: int | None  # samples per voxel at most


@dataclass(frozen=True)
class WorkUnit:
    """Voxels [start, stop) of one volume (whole blocks), or the whole volume when adaptive."""

    volume: str  # prim path
    start: int
    stop: int
    adaptive: bool = False


@dataclass
class UnitResult:
    """The results of one work unit, for voxels [start, stop) of its volume."""

    volume: str
    start: int
    stop: int
    L0: NDArray[np.float64]  # (n, 3)
    L1: NDArray[np.float64]  # (n, 3, 3)
    se_L0: NDArray[np.float64]  # (n, 3)
    se_L1: NDArray[np.float64]  # (n, 3, 3)
    backface: NDArray[np.float64]  # (n,) inside fraction
    samples: NDArray[np.int64]  # (n,)
    baked: int  # voxels sampled (not skipped as inside geometry)
    rays: int  # rays traced for it
    seconds: float  # wall seconds of the unit
    rounds: int = 1
    target_error: float | None = None
    over_target: int = 0
    scene_hash: str = ""  # the content hash of the scene that traced it (distributed check)


def plan_units(
    volumes: list[LightVolume], samples: int, adaptive: bool, unit_paths: int = UNIT_PATHS
) -> list[WorkUnit]:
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


def run_unit(
    integ: ProbeIntegrator,
    vol: LightVolume,
    origin: NDArray[np.float64],
    unit: WorkUnit,
    threads: int = 1,
    progress: Callable[[int], None] | None = None,
    target_error: float | None = None,
    deadline: float | None = None,
    max_samples: int | None = None,
    pool: ChunkRunner | None = None,
) -> UnitResult:
    """Integrate one work unit: its blocks (any order, `threads` at a time), or the whole
    volume's adaptive loop (its rounds' chunks on `pool`, e.g. an engines.RoundPool, when given).
    `progress` is the integrator's tick (may raise to stop)."""
    if integ.cache is not None:  # the volume's cache first (built if need be): not the unit's rays
        integ.cache.for_receiver(vol.source)
    t0 = time.perf_counter()
    rays0 = integ.tracer.rays
    vkey = volume_key(vol.path)
    if unit.adaptive:
        pts = voxel_centres(vol, 0, vol.voxel_count, origin)
        rx, ry, rz = vol.resolution
        res = integ.run(
            pts,
            vol.source,  # the receiver: a generated child's light links and cache are its parent's
            vkey,
            progress,
            target_error=target_error,
            deadline=deadline,
            max_samples=max_samples,
            resolution=(rx, ry, rz),
            pool=pool,
            spacing=vol.voxel_edge,
        )
        return _unit_result(unit, res, integ.tracer.rays - rays0, time.perf_counter() - t0, res.baked)
    n = unit.stop - unit.start
    out = _empty(unit, n)
    b = block_voxels(integ.samples)
    baked = [0]
    lock = threading.Lock()

    def block(first: int) -> None:
        last = min(first + b, vol.voxel_count)
        pts = voxel_centres(vol, first, last, origin)
        res = integ.run(pts, vol.source, block_key(vkey, first // b), progress, spacing=vol.voxel_edge)
        s = slice(first - unit.start, last - unit.start)
        out.L0[s], out.L1[s], out.se_L0[s], out.se_L1[s] = res.L0, res.L1, res.se_L0, res.se_L1
        out.backface[s], out.samples[s] = res.backface, res.samples
        with lock:
            baked[0] += res.baked

    firsts = range(unit.start, unit.stop, b)
    if threads > 1 and len(firsts) > 1:
        with ThreadPoolExecutor(min(threads, len(firsts))) as executor:
            for _ in executor.map(block, firsts):
                pass
    else:
        for f in firsts:
            block(f)
    out.baked = baked[0]
    out.rays = integ.tracer.rays - rays0
    out.seconds = time.perf_counter() - t0
    return out


def _empty(unit: WorkUnit, n: int) -> UnitResult:
    return UnitResult(
        unit.volume,
        unit.start,
        unit.stop,
        np.zeros((n, 3)),
        np.zeros((n, 3, 3)),
        np.zeros((n, 3)),
        np.zeros((n, 3, 3)),
        np.zeros(n),
        np.zeros(n, np.int64),
        0,
        0,
        0.0,
    )


def _unit_result(unit: WorkUnit, res: ProbeResult, rays: int, seconds: float, baked: int) -> UnitResult:
    return UnitResult(
        unit.volume,
        unit.start,
        unit.stop,
        res.L0,
        res.L1,
        res.se_L0,
        res.se_L1,
        res.backface,
        res.samples,
        baked,
        rays,
        seconds,
        res.rounds,
        res.target_error,
        res.over_target,
    )


class VolumeResults:
    """A volume's results filled in as its units arrive (any order): the only per-voxel memory
    a bake holds (RESULT_BYTES_PER_VOXEL per voxel)."""

    def __init__(self, vol: LightVolume):
        self.vol = vol
        n = vol.voxel_count
        self.res = ProbeResult(
            np.zeros((n, 3)),
            np.zeros((n, 3, 3)),
            np.zeros((n, 3)),
            np.zeros((n, 3, 3)),
            np.zeros(n),
            np.zeros(n, np.int64),
        )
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
