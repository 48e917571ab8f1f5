"""The adaptive stopping rule: which probes may stop sampling.

A stopping rule on a per-probe variance estimate is biased when that estimate can be 0 while
the mean is not (no replicate saw a rare contributor: the probe stops dark).  So a probe may
stop only when all of these hold:

- it has at least MIN_ROUNDS rounds of samples;
- its own standard error is above 0 (a probe whose replicates all agree exactly, e.g. all saw
  nothing, keeps sampling until the cap);
- its pooled error is at most the target.  The pooled error is the larger of its own error and
  the RMS error of the baked probes in its 3x3x3 neighbourhood (from the volume's grid), so a
  probe whose replicates happened to agree does not stop while its neighbours are still noisy.

Errors are relative to the volume's mean L0 (ProbeResult.error).  Only the decision to sample
more depends on the estimates; every sample taken is kept in the estimate.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.numeric.neighbours import box_sum

MIN_ROUNDS = 2


def pooled_error(error: np.ndarray, baked: np.ndarray, resolution: tuple[int, int, int] | None) -> np.ndarray:
    """(N,) max(own error, RMS error of the baked probes in the 3x3x3 neighbourhood); without a
    resolution (points not on a grid) the own error."""
    if resolution is None or int(np.prod(resolution)) != len(error):
        return error.copy()
    w = baked.astype(np.float64)
    e2 = np.where(baked, np.where(np.isfinite(error), error, 0.0) ** 2, 0.0)
    total = box_sum(np.stack([e2, w], axis=1), resolution)
    mean = total[:, 0] / np.maximum(total[:, 1], 1.0)
    pooled = np.sqrt(np.maximum(mean, np.where(np.isfinite(error), error, 0.0) ** 2))
    return np.where(np.isfinite(error), pooled, np.inf)


def may_stop(error: np.ndarray, pooled: np.ndarray, rounds: np.ndarray, target: float) -> np.ndarray:
    """(N,) bool: probes allowed to stop (see the module notes)."""
    return (rounds >= MIN_ROUNDS) & (error > 0) & (pooled <= target)
