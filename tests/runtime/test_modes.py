"""Evaluation modes: linear, Geomerics non-linear L1, hallucinated ZH3 (usdlightvol.runtime.modes):
the modes on a baked stage, and the formulas against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

import usdlightvol
from tests.support.runtime_scenes import baked_overlap, room_points
from usdlightvol import sh
from usdlightvol.errors import BakeError
from usdlightvol.runtime import modes


def _fibonacci(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _deltas(dirs, flux):
    """L0 (3,), L1 (3, 3) of delta lights: directions (K, 3), RGB flux (K, 3) (int L dw)."""
    return flux.sum(0) / (4 * np.pi), np.einsum("kc,kj->cj", flux, dirs) / (2 * np.pi)


@pytest.mark.parametrize("mode", modes.MODES)
def test_uniform_light_is_exact_in_every_mode(mode):
    n = _fibonacci(200)
    L0 = np.tile([0.3, 0.5, 0.7], (200, 1))
    assert np.allclose(modes.evaluate(L0, np.zeros((200, 3, 3)), n, mode), L0, atol=1e-12)


def test_geomerics_is_exact_facing_a_delta_light_and_zero_behind_it():
    l = np.array([0.0, 0.6, 0.8])
    L0, L1 = _deltas(l[None], np.array([[2.0, 1.0, 0.5]]))
    exact = np.array([2.0, 1.0, 0.5]) / np.pi  # E/pi facing it
    facing = modes.geomerics(L0[None], L1[None], l[None])[0]
    assert facing == pytest.approx(exact, rel=1e-12)
    assert modes.linear(L0[None], L1[None], l[None])[0] == pytest.approx(0.75 * exact, rel=1e-12)
    assert modes.geomerics(L0[None], L1[None], -l[None])[0] == pytest.approx([0, 0, 0], abs=1e-15)


@pytest.mark.parametrize("mode", ["geomerics", "zh3"])
def test_mean_over_normals_is_L0(mode):
    rng = np.random.default_rng(1)
    L0, L1 = _deltas(rng.normal(size=(3, 3)) / np.sqrt(3), rng.uniform(0.1, 1.0, size=(3, 3)))
    n = _fibonacci(200_000)
    v = modes.evaluate(np.tile(L0, (len(n), 1)), np.tile(L1, (len(n), 1, 1)), n, mode)
    assert v.mean(axis=0) == pytest.approx(L0, rel=2e-4)  # both conserve energy, as linear does


def test_zh3_matches_the_papers_radiance_sh_form():
    # independent: the hallucinated ZH3 of Roughton et al. written in plain radiance SH
    # coefficients c_lm = int L Y_lm, E(n) = sum_l A_l c_l Y_l(n), A = (pi, 2pi/3, pi/4)
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=(4, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    flux = rng.uniform(0.1, 2.0, size=(4, 3))
    y00, y1 = 0.5 / np.sqrt(np.pi), np.sqrt(3 / (4 * np.pi))
    c0 = flux.sum(0) * y00  # per channel
    c1 = np.einsum("kc,kj->cj", flux, dirs) * y1  # per channel, (x, y, z) order
    axis = np.array([0.2126, 0.7152, 0.0722]) @ c1
    axis /= np.linalg.norm(axis)
    n = _fibonacci(500)
    ratio = np.abs(c1 @ axis) / c0
    c2 = c0 * (0.08 * ratio + 0.6 * ratio**2)
    z = n @ axis
    y20 = np.sqrt(5 / (16 * np.pi)) * (3 * z * z - 1)
    E = np.pi * c0 * y00 + (2 * np.pi / 3) * (n @ c1.T) * y1 + (np.pi / 4) * c2 * y20[:, None]
    L0, L1 = _deltas(dirs, flux)
    got = modes.zh3(np.tile(L0, (500, 1)), np.tile(L1, (500, 1, 1)), n)
    assert np.allclose(got, E / np.pi, rtol=1e-10, atol=1e-12)


def test_non_linear_modes_read_a_small_sphere_light_better():
    t = np.radians(10.0)
    L = 1.0
    l0, l1 = sh.sphere_light(L, np.sin(t), 1.0)
    n = np.array([[0.0, 0.0, 1.0]])
    L0, L1 = np.full((1, 3), l0), np.tile([0.0, 0.0, l1], (1, 3, 1))
    exact = L * np.sin(t) ** 2
    err = {m: abs(modes.evaluate(L0, L1, n, m)[0, 0] - exact) / exact for m in modes.MODES}
    assert err["linear"] > 0.2 and err["geomerics"] < 0.02 and err["zh3"] < 0.1


def test_evaluate_takes_the_mode(tmp_path_factory):
    stage = baked_overlap(tmp_path_factory.mktemp("overlap"))
    pts, n = room_points(500)
    lin = usdlightvol.evaluate(str(stage), pts, n)
    assert np.array_equal(lin, usdlightvol.evaluate(str(stage), pts, n, mode="linear"))
    L0, L1 = usdlightvol.evaluate_sh(str(stage), pts)
    assert np.allclose(usdlightvol.evaluate(str(stage), pts, n, mode="geomerics"), modes.geomerics(L0, L1, n))
    assert np.allclose(usdlightvol.evaluate(str(stage), pts, n, mode="zh3"), modes.zh3(L0, L1, n))
    with pytest.raises(usdlightvol.BakeError, match="mode must be one of linear, geomerics, zh3"):
        usdlightvol.evaluate(str(stage), pts, n, mode="L2")


# the formulas exactly, against values worked out by hand (added for the mutation run)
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
