"""Pack-time colour correction (usdlightvol.store.colour): exposure, shadows, highlights, hue kept."""

from __future__ import annotations

import numpy as np
import pytest

from usdlightvol.store import colour


def _field(n=500, seed=0):
    rng = np.random.default_rng(seed)
    L0 = rng.uniform(0.0, 3.0, size=(n, 3)) * rng.uniform(0.01, 1.0, size=(n, 1))
    L1 = rng.normal(size=(n, 3, 3)) * 0.3 * L0[:, :, None]
    return L0, L1


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@pytest.mark.parametrize("e, s, h", [(1.0, 0.0, 0.0), (0.0, 1.5, 0.0), (0.0, 0.0, -1.0), (-0.5, 2.0, 1.0)])
def test_colour_correction_preserves_hue_and_directions(e, s, h):
    L0, L1 = _field()
    c0, c1 = colour.correct(L0, L1, e, s, h)
    assert np.allclose(_unit(c0), _unit(L0), atol=1e-12)  # L0's hue (RGB direction) kept
    assert np.allclose(_unit(c1), _unit(L1), atol=1e-12)  # each channel's L1 direction kept
    # magnitudes follow the documented gain exactly
    m = np.linalg.norm(L0, axis=1)
    mean = m.mean()
    w = m / (m + mean)
    assert np.allclose(np.linalg.norm(c0, axis=1), m * 2.0 ** (e + s * (1 - w) + h * w), rtol=1e-12)


def test_exposure_is_exact_and_zero_is_identity():
    L0, L1 = _field()
    c0, c1 = colour.correct(L0, L1, 2.0)
    assert np.allclose(c0, 4 * L0) and np.allclose(c1, 4 * L1)
    z0, z1 = colour.correct(L0, L1)
    assert np.array_equal(z0, L0) and np.array_equal(z1, L1)


def test_shadows_lift_dark_values_more_than_bright_ones():
    L0 = np.array([[0.01, 0.01, 0.01], [1.0, 1.0, 1.0], [100.0, 100.0, 100.0]])
    c0, _ = colour.correct(L0, np.zeros((3, 3, 3)), shadows=1.0)
    gain = c0[:, 0] / L0[:, 0]
    assert gain[0] > gain[1] > gain[2] > 1.0
    assert gain[0] == pytest.approx(2.0, rel=0.01)  # full stop near black
    c0, _ = colour.correct(L0, np.zeros((3, 3, 3)), highlights=-1.0)
    gain = c0[:, 0] / L0[:, 0]
    mean = np.linalg.norm(L0, axis=1).mean()
    w = 100 * np.sqrt(3) / (100 * np.sqrt(3) + mean)
    assert gain[2] == pytest.approx(2.0**-w, rel=1e-12) and gain[0] == pytest.approx(1.0, rel=0.01)
    assert gain[0] > gain[1] > gain[2]
