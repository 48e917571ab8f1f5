"""Exact values of stopping.decision_error and may_stop: a probe's stop is decided on its
neighbours' per-sample variance, leave-one-out, never on its own samples (issue 23, item 2)."""

import numpy as np

from usdlightvol.transport import stopping


def test_decision_error_is_the_neighbours_per_sample_variance_at_the_probes_own_count():
    err = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    n = np.array([16, 32, 16, 64, 16, 16])
    baked = np.array([True, True, True, True, True, False])
    got = stopping.decision_error(err, n, baked, (3, 2, 1))
    v = err**2 * n  # per-sample variances; probe 5 is not baked and counts for no one
    # 3x2 grid: columns 0 and 2 see two columns, column 1 all three; each probe left out
    others = {0: [1, 3, 4], 1: [0, 2, 3, 4], 2: [1, 4], 3: [0, 1, 4], 4: [0, 1, 2, 3], 5: [1, 2, 4]}
    want = [np.sqrt(np.mean(v[others[i]]) / n[i]) for i in range(6)]
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
    # the probe's own error does not enter its decision: change it, the decision stays
    err2 = err.copy()
    err2[1] = 7.0
    assert np.isclose(stopping.decision_error(err2, n, baked, (3, 2, 1))[1], got[1], rtol=1e-12)


def test_without_neighbours_the_volume_decides_and_a_lone_probe_itself():
    err = np.array([0.1, 0.2, 0.4])
    n = np.array([16, 16, 64])
    v = err**2 * n
    got = stopping.decision_error(err, n, np.ones(3, bool), None)  # points not on a grid
    np.testing.assert_allclose(
        got, [np.sqrt((v[1] + v[2]) / 2 / 16), np.sqrt((v[0] + v[2]) / 2 / 16), np.sqrt((v[0] + v[1]) / 2 / 64)]
    )
    # a grid whose only other probe is not baked: the volume has no other baked probe either
    assert stopping.decision_error(np.array([0.3, 0.1]), np.array([4, 4]), np.array([True, False]), (2, 1, 1))[0] == 0.3
    assert stopping.decision_error(np.array([0.25]), np.array([9]), np.array([True]), (1, 1, 1)).tolist() == [0.25]


def test_a_probe_with_a_non_finite_error_keeps_sampling_and_tells_its_neighbours_nothing():
    err = np.array([np.inf, 0.3, 0.1])
    got = stopping.decision_error(err, np.array([8, 8, 8]), np.ones(3, bool), (3, 1, 1))
    assert got[0] == np.inf and np.allclose(got[1:], [0.1, 0.3], rtol=1e-14)  # 1 sees only 2, and back
    nan = stopping.decision_error(np.array([np.nan, 0.1]), np.array([8, 8]), np.ones(2, bool), (2, 1, 1))
    assert nan[0] == np.inf and np.isclose(nan[1], 0.1, rtol=1e-14)  # no finite neighbour: itself


def test_may_stop_needs_rounds_a_spread_and_the_target():
    rounds = np.array([1, 2, 2, 2, 2])
    stop = stopping.may_stop(np.array([0.1, 0.0, 0.1, 0.3, 0.2]), rounds, 0.2)
    assert stop.tolist() == [False, False, True, False, True]
