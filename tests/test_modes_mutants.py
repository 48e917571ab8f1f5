"""Exact checks of modes.py's formulas against values worked out by hand (mutation testing)."""

from __future__ import annotations

import numpy as np
import pytest

from usdlightvol.errors import BakeError
from usdlightvol.runtime import modes


def _directions(seed, n=2000):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v, v / np.linalg.norm(v, axis=1, keepdims=True)


def test_check_mode_names_the_modes():
    for bad in ("bad", "LINEAR", 3, None):
        with pytest.raises(BakeError) as e:
            modes.check_mode(bad)
        assert str(e.value) == f"mode must be one of linear, geomerics, zh3, got {bad!r}"
    L0, L1, n = np.ones((1, 3)), np.zeros((1, 3, 3)), np.array([[0.0, 0.0, 1.0]])
    with pytest.raises(BakeError, match="mode must be one of"):
        modes.evaluate(L0, L1, n, mode="bad")


def test_evaluate_defaults_to_linear():
    L0 = np.array([[1.0, 2.0, 3.0]])
    L1 = np.array([[[0.1, 0.2, 0.3], [0.0, -0.5, 0.0], [0.25, 0.0, 0.0]]])
    n = np.array([[0.0, 1.0, 0.0]])
    assert modes.evaluate(L0, L1, n) == pytest.approx(np.array([[1.2, 1.5, 3.0]]), abs=1e-15)


def test_geomerics_at_a_quarter_by_hand():
    # r = |L1| / (2 L0) = 0.25 in every channel: p = 1.5, a = 0.75 / 1.25 = 0.6;
    # facing L1 (q = 1): 0.6 + 0.4 * 2.5 = 1.6; perpendicular (q = 1/2): 0.6 + 1 / (2 sqrt 2); away: 0.6
    L0 = np.array([2.0, 1.0, 4.0])
    axis = np.array([0.0, 0.6, 0.8])
    L1 = (0.5 * L0)[:, None] * axis[None, :]  # lengths 1, 0.5, 2
    n = np.array([axis, [1.0, 0.0, 0.0], -axis])
    got = modes.geomerics(np.tile(L0, (3, 1)), np.tile(L1, (3, 1, 1)), n)
    want = np.array([1.6, 0.6 + 1.0 / (2.0 * np.sqrt(2.0)), 0.6])[:, None] * L0[None, :]
    assert got == pytest.approx(want, rel=1e-12)


def test_geomerics_clamps_r_at_one_and_q_to_0_1():
    # |L1| = 3 L0 (r would be 1.5): treated as r = 1, so facing it gives 4 L0 and facing away 0
    # (q is clamped to [0, 1] against rounding: unclamped, q^p is NaN where q lands just below 0)
    v, n = _directions(11)
    L0 = np.full((len(v), 3), 0.5)
    L1 = np.repeat((1.5 * n)[:, None, :], 3, axis=1)
    assert modes.geomerics(L0, L1, n) == pytest.approx(np.full_like(L0, 2.0), rel=1e-14)
    away = modes.geomerics(L0, L1, -n)
    assert np.isfinite(away).all() and away == pytest.approx(np.zeros_like(L0), abs=1e-14)
    # r = 0.25 facing away: a L0, finite
    L1 = np.repeat((0.25 * n)[:, None, :], 3, axis=1)
    assert modes.geomerics(L0, L1, -n) == pytest.approx(np.full_like(L0, 0.3), rel=1e-12)


def test_non_positive_L0_gives_zero_in_the_non_linear_modes():
    L0 = np.array([[0.0, -1.0, 1.0]])
    L1 = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]]])
    n = np.array([[0.0, 0.0, 1.0]])
    with np.errstate(all="raise"):
        g = modes.geomerics(L0, L1, n)
        z = modes.zh3(L0, L1, n)
    assert g.tolist() == [[0.0, 0.0, 1.0]]
    lin = modes.linear(L0, L1, n)
    assert z == pytest.approx(lin, abs=0.0)  # no L2 band where L0 <= 0 or L1 = 0 (blue)
    L1 = np.array([[[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]]])
    z = modes.zh3(L0, L1, n)
    assert np.isfinite(z).all() and z[0, :2] == pytest.approx(modes.linear(L0, L1, n)[0, :2], abs=0.0)
