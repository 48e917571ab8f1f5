"""Per-probe low-discrepancy sample numbers that continue across adaptive rounds.

Each of K replicates has its own Owen-scrambled Sobol sequence (scipy.stats.qmc.Sobol, seeded
by (seed, replicate)).  Round j of a probe uses points [j M, (j + 1) M) of every replicate's
sequence (M = samples per replicate per round), so after J rounds a probe holds the first J M
points of each sequence rather than J re-randomised copies of the same M points, and its error
keeps the QMC rate.  Each probe XORs every replicate's points with its own random digital
shift (30 bits per dimension, a hash of (seed, volume, probe, replicate, dimension)), fixed
across rounds: a digital shift keeps the Sobol net structure, makes each point uniform on
[0, 1)^D (so every replicate's estimate is unbiased) and decorrelates neighbouring probes.
Replicates stay independent, so their spread is an honest standard error.  Numbers are the
centres of 2^-30 cells, inside (0, 1).

`continues=False` gives the older scheme for comparison: every round re-randomises the first
M points with fresh shifts (it converges at the plain Monte Carlo rate across rounds).
"""

from __future__ import annotations

import threading
import warnings

import numpy as np
from scipy.stats import qmc

BITS = 30
_SCALE = 2.0**-BITS
_MASK = np.uint64((1 << BITS) - 1)


def _mix(x: np.ndarray | np.uint64) -> np.ndarray:
    """splitmix64 finaliser, vectorised over uint64 (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        x = np.asarray(x, np.uint64)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


class ProbeSequence:
    """Sample numbers for K replicates x M points per round, D dimensions."""

    def __init__(self, replicates: int, per_round: int, dims: int, seed: int, continues: bool = True):
        self.k, self.m, self.dims = int(replicates), int(per_round), int(dims)
        self.seed = int(seed)
        self.continues = continues
        self._engines = [
            qmc.Sobol(self.dims, scramble=True, seed=np.random.default_rng([self.seed, 0x50B0, r]))
            for r in range(self.k)
        ]
        self._blocks: list[np.ndarray] = []  # block j: (K, M, D) uint32 points [j M, (j + 1) M)
        self._lock = threading.Lock()

    def block(self, j: int) -> np.ndarray:
        """(K, M, D) uint32: the j-th block of M points of every replicate's sequence."""
        with self._lock:
            while len(self._blocks) <= j:
                with warnings.catch_warnings():  # blocks of M need not be powers of two
                    warnings.simplefilter("ignore", UserWarning)
                    pts = np.stack([e.random(self.m) for e in self._engines])
                self._blocks.append(np.rint(pts * 2.0**BITS).astype(np.uint32))
            return self._blocks[j]

    def shifts(self, probes: np.ndarray, volume: int, round_index: int = 0) -> np.ndarray:
        """(V, K, D) uint32 digital shifts of the given probe indices (fixed across rounds
        unless the sequence does not continue)."""
        salt = 0 if self.continues else round_index + 1
        key = _mix(
            _mix(np.uint64(self.seed & 0xFFFFFFFF))
            ^ _mix(np.uint64(int(volume) + 1))
            ^ _mix(np.uint64(salt) + np.uint64(0x632BE59BD9B4E019))
        )
        idx = (
            np.asarray(probes, np.uint64)[:, None, None] * np.uint64(self.k * self.dims)
            + np.arange(self.k, dtype=np.uint64)[None, :, None] * np.uint64(self.dims)
            + np.arange(self.dims, dtype=np.uint64)[None, None, :]
        )
        h = _mix(idx ^ key)
        return (h & _MASK).astype(np.uint32)

    def numbers(self, probes: np.ndarray, volume: int, round_index: int) -> np.ndarray:
        """(V * K * M, D) float64 in (0, 1) for these probes in this round, ordered probe,
        replicate, point (the order the integrator's paths use)."""
        pts = self.block(round_index if self.continues else 0)
        u = pts[None, :, :, :] ^ self.shifts(probes, volume, round_index)[:, :, None, :]
        return ((u.astype(np.float64) + 0.5) * _SCALE).reshape(-1, self.dims)
