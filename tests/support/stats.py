"""The statistical checks the tests share: chi-square of binned samples, z-scores and k-sigma bounds.

Each returns a number or a bool; the test keeps its own threshold (a p-value floor, a k, an RMS
band), so what a test demands stays written in the test.

    assert chi_square(counts, expected, min_expected=5, low="drop") > 1e-3
    assert rms(z_scores(on.L0, off.L0, on.se_L0, off.se_L0)) < 1.5
    assert within_sigmas(res.L0, ref, res.se_L0, 4, slack=1e-3 * ref)
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import stats


def chi_square(
    observed: np.ndarray,
    expected: np.ndarray | None = None,
    *,
    min_expected: float = 0.0,
    low: Literal["pool", "drop"] = "pool",
    slack: float = 0.0,
    rescale: bool = False,
) -> float:
    """p-value of Pearson's chi-square of bin counts against expected counts (uniform over the
    bins when expected is None), with len(bins) - 1 degrees of freedom (scipy.stats.chi2).

    Bins whose expected count is <= min_expected are pooled into one bin (low="pool") or left
    out (low="drop"); rescale scales the expected counts of the bins kept to the observed total
    (for expected counts from a quadrature whose total is not exactly the sample count); slack
    adds (slack x expected)^2 to each bin's variance, for the quadrature's own relative error."""
    obs = np.asarray(observed, float).ravel()
    exp = np.full(obs.size, obs.mean()) if expected is None else np.asarray(expected, float).ravel()
    keep = exp > min_expected
    o, e = obs[keep], exp[keep]
    if low == "pool" and not keep.all() and exp[~keep].sum() > 0:
        o, e = np.append(o, obs[~keep].sum()), np.append(e, exp[~keep].sum())
    if rescale:
        e = e * o.sum() / e.sum()
    statistic = float(((o - e) ** 2 / (e + (slack * e) ** 2)).sum())
    return float(stats.chi2.sf(statistic, o.size - 1))


def z_scores(a: np.ndarray, b: np.ndarray, se_a: np.ndarray, se_b: np.ndarray | float = 0.0) -> np.ndarray:
    """(a - b) / sqrt(se_a^2 + se_b^2): the difference of two independent estimates (or of an
    estimate and an exact value, se_b = 0) in units of its standard error."""
    return (np.asarray(a) - np.asarray(b)) / np.sqrt(np.asarray(se_a) ** 2 + np.asarray(se_b) ** 2)


def rms(z: np.ndarray) -> float:
    """Root mean square: about 1 for z-scores whose standard errors are honest."""
    return float(np.sqrt(np.mean(np.asarray(z) ** 2)))


def se_of_mean(se: np.ndarray) -> float:
    """Standard error of the mean of n independent estimates with standard errors se."""
    se = np.asarray(se, float)
    return float(np.sqrt(np.sum(se**2)) / se.size)


def mean_within_sigmas(x: np.ndarray, k: float, axis: int | None = None) -> bool:
    """|mean(x)| < k / sqrt(n) (along axis, every one): the mean of n samples of at most unit
    variance is zero within k of its standard deviations."""
    x = np.asarray(x, float)
    n = x.size if axis is None else x.shape[axis]
    return bool(np.all(np.abs(np.mean(x, axis=axis)) < k / np.sqrt(n)))


def within_sigmas(
    estimate: np.ndarray, truth: np.ndarray, se: np.ndarray, k: float, slack: float | np.ndarray = 0.0
) -> bool:
    """Every |estimate - truth| <= k se + slack (slack: an allowance for a known bias)."""
    return bool(np.all(np.abs(np.asarray(estimate) - np.asarray(truth)) <= k * np.asarray(se) + slack))
