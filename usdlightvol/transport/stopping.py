"""The adaptive stopping rule: which probes may stop sampling.

A stopping rule on a probe's own variance estimate is biased where light arrives by rare
paths: a probe whose samples missed them has both a low mean and a low spread, so it stops
first and stays dark (measured: a room lit through a hidden ceiling hole, -4.35% +- 0.80% at a
target of 0.25, the first probes to stop 19-25% low).  So the decision never looks at the
probe's own samples: a probe's error is judged from its neighbours' per-sample variance,
leave-one-out (decision_error).  The probe's own estimate is then independent of when it
stops, so keeping every sample in it is unbiased (up to the weak coupling through the
neighbours' own stopping times, measured in bench/stopping_bias.py).  A probe may stop only
when all of these hold:

- it has at least MIN_ROUNDS rounds of samples;
- the decision error is above 0 (where no neighbour has seen any spread yet, e.g. all saw
  nothing, the probe keeps sampling until the cap);
- the decision error is at most the target.

Decision error of probe i: sqrt(mean over the other baked probes of its 3x3x3 neighbourhood of
error_j^2 samples_j, divided by samples_i), i.e. their per-sample variance at i's sample count
(Monte Carlo's rate; randomised QMC converges faster, so this errs on the side of sampling).  A
probe without baked neighbours takes the other probes of its volume; a lone probe its own.
Errors are relative to the volume's mean L0 (ProbeResult.error).
"""

from __future__ import annotations

import numpy as np

from usdlightvol.numeric.neighbours import box_sum

MIN_ROUNDS = 2


def decision_error(
    error: np.ndarray, samples: np.ndarray, baked: np.ndarray, resolution: tuple[int, int, int] | None
) -> np.ndarray:
    """(N,) the error each probe's stop is decided on (module notes): its neighbours'
    per-sample variance (error^2 x samples, leave-one-out) at its own sample count.  Without a
    resolution (points not on a grid) the neighbourhood is every other baked probe."""
    n = np.maximum(np.asarray(samples, np.float64), 1.0)
    error = np.asarray(error, np.float64)
    fine = np.isfinite(error)
    w = (baked & fine).astype(np.float64)  # a non-finite error says nothing of the neighbours
    var = np.where(w > 0, np.where(fine, error, 0.0) ** 2 * n, 0.0)
    if resolution is not None and int(np.prod(resolution)) == len(error):
        total = box_sum(np.stack([var, w], axis=1), resolution)
        s, c = total[:, 0] - var, total[:, 1] - w
    else:
        s, c = np.zeros(len(error)), np.zeros(len(error))
    alone = c <= 0  # no baked neighbour: the volume's other probes
    if alone.any():
        s = np.where(alone, var.sum() - var, s)
        c = np.where(alone, w.sum() - w, c)
    pooled = np.where(c > 0, s / np.maximum(c, 1.0), var)  # a lone probe: its own
    return np.where(fine, np.sqrt(pooled / n), np.inf)  # its own error not finite: keeps sampling


def may_stop(decision: np.ndarray, rounds: np.ndarray, target: float) -> np.ndarray:
    """(N,) bool: probes allowed to stop (see the module notes)."""
    return (rounds >= MIN_ROUNDS) & (decision > 0) & (decision <= target)
