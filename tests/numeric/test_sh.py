"""sh.py against independent computations: the evaluation's channel/axis layout, deringing's
exact formula and guarantee, and the sphere-light SH from numerical integration."""

import numpy as np
import pytest
from scipy import integrate

from usdlightvol import sh


def test_constants_are_the_real_sh_and_cosine_lobe_values():
    assert sh.Y00 == pytest.approx(0.5 / np.sqrt(np.pi), abs=1e-6)
    assert sh.Y1 == pytest.approx(np.sqrt(3.0 / (4.0 * np.pi)), abs=1e-6)
    assert sh.COSINE_LOBE_0 == pytest.approx(np.pi) and sh.COSINE_LOBE_1 == pytest.approx(2.0 * np.pi / 3.0)


def test_evaluate_is_l0_plus_the_channel_vector_dot_n():
    rng = np.random.default_rng(1)
    L0 = rng.random((7, 3))
    L1 = rng.normal(size=(7, 3, 3))
    n = rng.normal(size=(7, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    out = sh.evaluate(L0, L1, n)
    for c in range(3):  # channel c uses the row L1[:, c, :] (three small loops)
        expect = L0[:, c] + L1[:, c, 0] * n[:, 0] + L1[:, c, 1] * n[:, 1] + L1[:, c, 2] * n[:, 2]
        assert np.allclose(out[:, c], expect, rtol=0, atol=1e-12)


def test_evaluate_of_a_projected_delta_light_gives_clamped_cosine_mean():
    """A delta light of irradiance E from direction l: L0 = E / 4pi, L1 = E l / 2pi; facing it
    the model reads 3E / 4pi (the L1 under-read of E / pi is the model)."""
    E, l = 2.0, np.array([0.0, 0.6, 0.8])
    L0 = np.full((1, 3), E / (4 * np.pi))
    L1 = np.tile(E * l / (2 * np.pi), (1, 3, 1))
    assert sh.evaluate(L0, L1, l[None])[0] == pytest.approx(np.full(3, 3 * E / (4 * np.pi)))
    assert sh.evaluate(L0, L1, -l[None])[0] == pytest.approx(np.full(3, -E / (4 * np.pi)))


def test_dering_follows_the_formula_and_removes_negative_lobes():
    rng = np.random.default_rng(2)
    L0 = rng.random((500, 3))
    L1 = rng.normal(size=(500, 3, 3)) * rng.random((500, 1, 1)) * 2.0
    L1[0] = 0.0  # zero vectors stay zero, no NaN
    new = sh.dering(L0, L1)
    mag = np.linalg.norm(L1, axis=-1)
    expect_mag = np.minimum(L0, 0.565 * mag)
    assert np.all(np.isfinite(new)) and np.all(new[0] == 0.0)
    assert np.allclose(np.linalg.norm(new, axis=-1), expect_mag, rtol=1e-12, atol=1e-15)
    nz = mag > 0
    cos = np.einsum("ncj,ncj->nc", new, L1)[nz] / (np.linalg.norm(new, axis=-1)[nz] * mag[nz])
    assert np.allclose(cos, 1.0)  # direction kept
    assert np.all(L0 - np.linalg.norm(new, axis=-1) >= -1e-12)  # min over n of L0 + dot(L1, n)
    # both branches of the min occur in this data
    assert np.any(L0 < 0.565 * mag) and np.any(L0 > 0.565 * mag)


def test_dering_keeps_input_unchanged_and_shape():
    L0 = np.array([[1.0, 2.0, 3.0]])
    L1 = np.ones((1, 3, 3))
    before = L1.copy()
    out = sh.dering(L0, L1)
    assert out.shape == (1, 3, 3) and np.array_equal(L1, before)
    assert out[0, 0] == pytest.approx(np.full(3, 0.565))  # 0.565 sqrt(3) < L0: scaled by 0.565
    assert np.linalg.norm(out[0, 0]) == pytest.approx(min(1.0, 0.565 * np.sqrt(3)))


@pytest.mark.parametrize("radius,distance", [(0.5, 0.6), (1.0, 3.0), (0.1, 10.0)])
def test_sphere_light_matches_numerical_integration(radius, distance):
    L = 3.0
    t = np.arcsin(radius / distance)
    # integrate over the cap about +z: dw = sin(theta) dtheta dphi, L1 along the axis uses cos(theta)
    l0 = L * 2 * np.pi * integrate.quad(np.sin, 0, t)[0] / (4 * np.pi)
    l1 = L * 2 * np.pi * integrate.quad(lambda th: np.sin(th) * np.cos(th), 0, t)[0] / (2 * np.pi)
    got0, got1 = sh.sphere_light(L, radius, distance)
    assert got0 == pytest.approx(l0, rel=1e-9) and got1 == pytest.approx(l1, rel=1e-9)


def test_dering_of_zero_vectors_is_silent():
    """Zero L1 (also under a negative L0, the divide-by-zero case) gives 0 with no warning."""
    import warnings

    L0 = np.array([[1.0, 0.0, -1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = sh.dering(L0, np.zeros((1, 3, 3)))
    assert np.array_equal(out, np.zeros((1, 3, 3)))
