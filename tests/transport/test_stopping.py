"""Exact values of stopping.pooled_error in the cases the mutation run found untested: a probe
whose error is not finite, and a probe with a single baked neighbour."""

import numpy as np

from usdlightvol.transport import stopping


def test_a_baked_probe_with_infinite_error_adds_zero_to_its_neighbours_pool():
    """Infinite error (ProbeResult.error when the volume's mean L0 is 0) counts as a baked
    neighbour with error 0; the probe itself keeps an infinite pooled error."""
    err = np.array([np.inf, 0.3, 0.1])
    baked = np.array([True, True, True])
    pooled = stopping.pooled_error(err, baked, (3, 1, 1))
    # probe 1 sees all three (0 + 0.09 + 0.01) / 3; probe 2 sees probes 1 and 2: (0.09 + 0.01) / 2
    assert pooled[0] == np.inf
    assert pooled[1] == np.sqrt(0.09)  # its own error is larger than sqrt(0.1 / 3)
    assert np.isclose(pooled[2], np.sqrt((0.09 + 0.01) / 2), rtol=1e-15)
    nan = stopping.pooled_error(np.array([np.nan, 0.1]), np.array([True, True]), (2, 1, 1))
    assert nan[0] == np.inf and np.isclose(nan[1], 0.1, rtol=1e-15)  # sqrt((0 + 0.01) / 2) < 0.1


def test_an_unbaked_probe_with_one_baked_neighbour_takes_that_neighbours_error():
    err = np.array([0.1, 0.05])
    pooled = stopping.pooled_error(err, np.array([True, False]), (2, 1, 1))
    # probe 1: the mean over the single baked probe is 0.01, so the pool is 0.1, above its own 0.05
    assert np.allclose(pooled, [0.1, 0.1], rtol=1e-15, atol=0)
