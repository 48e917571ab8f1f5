"""The compiled kernels (kernels.py) against the numpy code they replace: same numbers."""
from __future__ import annotations

import numpy as np
import pytest

from usdlightvol import kernels, lights, sampling

pytestmark = pytest.mark.skipif(not kernels.COMPILED, reason="numba not available")


@pytest.fixture
def numpy_path():
    saved = kernels.ENABLED
    kernels.ENABLED = False
    yield
    kernels.ENABLED = saved


def _rect():
    ex = np.array([0.3, 0.0, 0.1])
    ey = np.cross(np.array([0.0, 1.0, 0.0]), ex / np.linalg.norm(ex)) * 0.2
    return lights.AreaLight("/R", np.array([2.0, 3.0, 4.0]), centre=np.array([0.1, 1.0, -0.2]), ex=ex,
                            ey=-ey, ez=np.cross(ex, ey), shape="rect")


def _points(rng, n):
    # near (spherical sampling), far (area sampling), behind the light, and on its plane
    near = rng.normal(size=(n, 3)) * 0.4 + [0.1, 0.5, -0.2]
    far = rng.normal(size=(n, 3)) * 0.5 + [5.0, -20.0, 3.0]
    return np.concatenate([near, far, near + [0, 1.5, 0], np.array([[0.1, 1.0, -0.2], [0.5, 1.0, 0.0]])])


def test_rect_sample_and_pdf_match_numpy():
    rng = np.random.default_rng(1)
    light = _rect()
    p = _points(rng, 500)
    u = rng.random((len(p), 2))
    kernels.ENABLED = True
    try:
        a = light.sample(p, u)
        pa = light.pdf(p, a.wi)
        kernels.ENABLED = False
        b = light.sample(p, u)
        pb = light.pdf(p, b.wi)
    finally:
        kernels.ENABLED = kernels.COMPILED
    for x, y in ((a.wi, b.wi), (a.dist, b.dist), (a.value, b.value), (a.pdf, b.pdf), (pa, pb)):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
    # the spherical branch was exercised and is exact: value = L x solid angle = L / pdf
    sph = np.isfinite(a.pdf) & (a.pdf > 0)
    assert sph.sum() > 400


def test_rect_pdf_random_directions_match_numpy(numpy_path):
    rng = np.random.default_rng(2)
    light = _rect()
    p = _points(rng, 300)
    aim = light.sample(p, rng.random((len(p), 2))).wi
    w = np.where(rng.random((len(p), 1)) < 0.5, aim, sampling.uniform_sphere(rng.random((len(p), 2))))
    ref = light.pdf(p, w)
    kernels.ENABLED = True
    np.testing.assert_allclose(light.pdf(p, w), ref, rtol=1e-9, atol=1e-12)
    assert (ref > 0).sum() > 100 and (ref == 0).sum() > 300


def test_sphere_kernels_match_numpy():
    rng = np.random.default_rng(3)
    n = 2000
    p = rng.normal(size=(n, 3))
    c = rng.normal(size=(n, 3))
    r = rng.random(n) * 0.8
    u = rng.random((n, 2))
    wa, da, sa = kernels.sphere_sample(p, u, c, r)
    wb, db, sb = lights.sphere_sample(p, u, c, r)
    np.testing.assert_allclose(wa, wb, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(da, db, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(sa, sb, rtol=1e-9, atol=1e-12)
    w = np.where(rng.random((n, 1)) < 0.5, wa, sampling.uniform_sphere(rng.random((n, 2))))
    np.testing.assert_allclose(kernels.sphere_pdf(p, w, c, r), lights.sphere_pdf(p, w, c, r), rtol=1e-9)


def test_direction_kernels_match_numpy():
    rng = np.random.default_rng(4)
    u = rng.random((1000, 2))
    u[0] = 0.5                                   # the disk's centre
    nrm = sampling.uniform_sphere(rng.random((1000, 2)))
    nrm[1] = [0, 0, -1.0]
    np.testing.assert_allclose(kernels.uniform_sphere(u), sampling.uniform_sphere(u), rtol=1e-12, atol=1e-15)
    d, pdf = kernels.cosine_hemisphere(u, nrm)
    np.testing.assert_allclose(d, sampling.cosine_hemisphere(u, nrm), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(pdf, np.maximum(np.einsum("ij,ij->i", d, nrm), 0) / np.pi, rtol=1e-12)


def test_scatter_add_matches_add_at():
    rng = np.random.default_rng(5)
    acc = np.zeros((10, 3))
    rows = rng.integers(0, 10, 500)
    v = rng.random((500, 3))
    s = rng.random(500)
    kernels.scatter_add(acc, rows, v, s)
    ref = np.zeros((10, 3))
    np.add.at(ref, rows, v * s[:, None])
    np.testing.assert_allclose(acc, ref, rtol=1e-12)
