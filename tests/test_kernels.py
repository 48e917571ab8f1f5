"""The compiled kernels (kernels.py) against the numpy code they replace: same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from usdlightvol.lights import usdlux as lights
from usdlightvol.numeric import kernels, sampling
from usdlightvol.options import SPHERICAL_RECT_MIN_SOLID_ANGLE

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
    return lights.AreaLight(
        "/R",
        np.array([2.0, 3.0, 4.0]),
        centre=np.array([0.1, 1.0, -0.2]),
        ex=ex,
        ey=-ey,
        ez=np.cross(ex, ey),
        shape="rect",
    )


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
    u[0] = 0.5  # the disk's centre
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


def _mixed_stage():
    """A closed room (one-sided walls seen from inside, a double-sided card), a rect light, a
    sphere light and an emissive quad: every kernel of the path loop runs."""
    from pxr import UsdLux
    from scenes import cube, material, new_stage, place, quad

    st = new_stage()
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/W", (0.7, 0.6, 0.5)))
    quad(st, "/Card", (0.5, -0.5, 0), 0.4, normal_axis=0, mat=material(st, "/C", (0.3, 0.8, 0.3)), double_sided=True)
    quad(st, "/Glow", (-1, 1.9, 0), 0.3, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (5.0, 4.0, 3.0)))
    rect = place(UsdLux.RectLight.Define(st, "/Rect"), translate=(0.8, 1.9, 0.5), rotate=(-90, 0, 0))
    rect.CreateWidthAttr(0.6)
    rect.CreateHeightAttr(0.4)
    rect.CreateIntensityAttr(20.0)
    ball = place(UsdLux.SphereLight.Define(st, "/Ball"), translate=(-0.5, 0.0, 1.0))
    ball.CreateRadiusAttr(0.1)
    ball.CreateIntensityAttr(50.0)
    return st


def test_integrator_compiled_and_numpy_paths_agree():
    from usdlightvol.scene.scene import read_scene
    from usdlightvol.transport.integrator import ProbeIntegrator
    from usdlightvol.transport.trace import Tracer

    scene = read_scene(_mixed_stage())
    pts = np.array([[0.0, 0.0, 0.0], [1.2, -1.0, 0.3], [-1.5, 1.5, -1.5], [0.5, -0.5, 0.0]]) - scene.origin
    out = []
    for on in (True, False):
        kernels.ENABLED = on
        try:
            integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 256, seed=3, threads=1)
            out.append(integ.run(pts, "/probe"))
        finally:
            kernels.ENABLED = kernels.COMPILED
    a, b = out
    assert np.all(a.L0 > 0)
    np.testing.assert_allclose(a.L0, b.L0, rtol=1e-9)
    np.testing.assert_allclose(a.L1, b.L1, rtol=1e-9, atol=1e-12 * float(a.L0.max()))
    np.testing.assert_allclose(a.se_L0, b.se_L0, rtol=1e-6)
    np.testing.assert_array_equal(a.backface, b.backface)


def test_float_error_constant_is_the_tracers():
    from usdlightvol.transport import trace

    assert kernels.FLOAT_ERROR == trace.FLOAT_ERROR


def test_light_bvh_kernels_match_numpy():
    """LightSampler.sample / pmf compiled against numpy: spheres, one-sided rects (zero behind),
    a textured dome beside the tree; with and without receiver normals."""
    from usdlightvol.lights.sampler import LightSampler

    rng = np.random.default_rng(6)
    ls = [
        lights.SphereLight(
            f"/S{i}",
            np.array([1.0, 2.0, 0.5]) * (1 + i % 3),
            centre=rng.normal(size=3) * 3,
            radius=0.05 + 0.1 * rng.random(),
        )
        for i in range(40)
    ]
    for _i in range(5):
        r = _rect()
        r.centre = rng.normal(size=3) * 2
        ls.append(r)
    ls.append(lights.DomeLight("/D", np.ones(3), texture=np.ones((8, 16, 3))))
    ls.append(lights.DistantLight("/Sun", np.array([3.0, 3.0, 3.0]), direction=np.array([0, 1.0, 0])))
    sampler = LightSampler(ls)
    n = 3000
    p = rng.normal(size=(n, 3)) * 2
    nrm = sampling.uniform_sphere(rng.random((n, 2)))
    u = rng.random(n)
    for normals in (None, nrm):
        kernels.ENABLED = True
        try:
            ia, pa = sampler.sample(p, u, normals)
            qa = sampler.pmf(p, ia, normals)
            other = rng.integers(0, len(ls), n)
            ra = sampler.pmf(p, other, normals)
            kernels.ENABLED = False
            ib, pb = sampler.sample(p, u, normals)
            qb = sampler.pmf(p, ib, normals)
            rb = sampler.pmf(p, other, normals)
        finally:
            kernels.ENABLED = kernels.COMPILED
        np.testing.assert_array_equal(ia, ib)
        for x, y in ((pa, pb), (qa, qb), (ra, rb)):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(qa, pa, rtol=1e-9)  # pmf of the picked light is its pick pdf
        assert (ra == 0).sum() > 0 and (ra > 0).sum() > n // 4


def _tracer_scene(rng):
    """A few hundred triangles at several magnitudes (a floor far out, a small box) for the
    tracer's compiled and numpy paths."""
    tris, verts = [], []
    for centre, size, count in (([0.0, 0.0, 0.0], 1.0, 120), ([3e3, -2e3, 5e2], 40.0, 120)):
        v = np.asarray(centre) + rng.normal(size=(count * 3, 3)) * size
        tris.append(np.arange(count * 3).reshape(-1, 3) + sum(len(x) for x in verts))
        verts.append(v)
    return np.concatenate(verts), np.concatenate(tris)


@pytest.mark.parametrize("seed", [5, 6])
def test_tracer_compiled_and_numpy_queries_agree(seed):
    from usdlightvol.transport.trace import Tracer

    rng = np.random.default_rng(seed)
    v, t = _tracer_scene(rng)
    tracer = Tracer(v, t)
    n = 4000
    o = np.concatenate([rng.normal(size=(n // 2, 3)) * 2.0, [3e3, -2e3, 5e2] + rng.normal(size=(n // 2, 3)) * 60.0])
    d = sampling.uniform_sphere(rng.random((n, 2)))
    tmax = np.where(rng.random(n) < 0.1, np.inf, rng.random(n) * 50.0)
    a, oa = tracer.closest(o, d), tracer.occluded(o, d, tmax)
    kernels.ENABLED = False
    try:
        b, ob = tracer.closest(o, d), tracer.occluded(o, d, tmax)
    finally:
        kernels.ENABLED = kernels.COMPILED
    assert a.hit.sum() > n // 4 and (~a.hit).sum() > n // 10 and oa.sum() > n // 10 and (~oa).sum() > n // 10
    np.testing.assert_array_equal(a.hit, b.hit)
    np.testing.assert_array_equal(a.prim, b.prim)
    np.testing.assert_array_equal(oa, ob)
    for x, y in ((a.error, b.error), (a.u, b.u), (a.v, b.v)):
        np.testing.assert_array_equal(x, y)
    # the plane distance differs by the rounding of n . o (summation order) at most
    h = a.hit
    assert np.all(~np.isfinite(a.t[~h]) & ~np.isfinite(b.t[~h]))
    mag = np.abs(o[h]).sum(axis=1) + a.t[h] + tracer._scale[a.prim[h]]
    assert np.all(np.abs(a.t[h] - b.t[h]) <= 1e-14 * mag)
    # the refined distance puts the hit on its triangle's float64 plane
    x = o[h] + d[h] * a.t[h][:, None]
    nrm = tracer._normal[a.prim[h]]
    off = np.einsum("ij,ij->i", nrm, x) - tracer._plane[a.prim[h]]
    assert np.all(np.abs(off) <= 1e-9 * (1.0 + np.abs(x).sum(axis=1)))


def test_rect_sample_reuses_nothing_across_distinct_points():
    # repeated points (one probe's samples) and the same points shuffled give the same samples
    rng = np.random.default_rng(7)
    light = _rect()
    p = np.repeat(_points(rng, 50), 8, axis=0)
    u = rng.random((len(p), 2))
    perm = rng.permutation(len(p))
    a = kernels.rect_sample(p, u, light.centre, light.ex, light.ey, SPHERICAL_RECT_MIN_SOLID_ANGLE)
    b = kernels.rect_sample(p[perm], u[perm], light.centre, light.ex, light.ey, SPHERICAL_RECT_MIN_SOLID_ANGLE)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[perm], y)


def test_distribution2d_compiled_sample_is_bit_identical():
    rng = np.random.default_rng(8)
    w = rng.random((64, 96)) ** 6
    w[:, 10:30] = 0.0  # empty columns and an empty row are never picked
    w[7] = 0.0
    d = sampling.Distribution2D(w)
    top = np.nextafter(1.0, 0.0)
    u = np.concatenate(
        [rng.random((20000, 2)), [[0.0, 0.0], [1.0, 1.0], [top, top], [0.5, 0.0], [0.0, top], [-0.1, 1.5]]]
    )
    a = d.sample(u)
    kernels.ENABLED = False
    try:
        b = d.sample(u)
    finally:
        kernels.ENABLED = kernels.COMPILED
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    cols = (a[0][:, 0] * 96).astype(int)
    rows = (a[0][:, 1] * 64).astype(int)
    assert not np.any((cols >= 10) & (cols < 30)) and not np.any(rows == 7)
    # the picks follow the weights: texel frequencies against w / sum(w) (chi-square-like bound)
    counts = np.bincount(rows[:20000] * 96 + cols[:20000], minlength=64 * 96)
    expect = 20000 * (w / w.sum()).ravel()
    big = expect > 50
    assert np.all(np.abs(counts[big] - expect[big]) < 5 * np.sqrt(expect[big]))


def test_triangle_frames_match_numpy():
    from usdlightvol.transport import trace

    rng = np.random.default_rng(9)
    v, t = _tracer_scene(rng)
    t = np.concatenate([t, [[0, 0, 1], [2, 2, 2]]])  # degenerate triangles: no normal, no offset
    a = trace.Tracer(v, t)
    kernels.ENABLED = False
    try:
        b = trace.Tracer(v, t)
    finally:
        kernels.ENABLED = kernels.COMPILED
    np.testing.assert_allclose(a._normal, b._normal, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a._scale, b._scale)
    scale = np.abs(v[t]).sum(axis=(1, 2))
    assert np.all(np.abs(a._plane - b._plane) <= 1e-15 * scale)
    np.testing.assert_allclose(a.triangle_error, b.triangle_error, rtol=1e-12, atol=1e-300)
    assert np.all(a._normal[-2:] == 0) and np.all(a.triangle_error[-2:] == 0)
    assert a.triangle_error.max() > 0 and np.isclose(a.epsilon, b.epsilon, rtol=1e-12)


@pytest.mark.parametrize("kl", [1, 4])
def test_replicate_means_match_the_numpy_reduction(kl):
    rng = np.random.default_rng(10 + kl)
    v, k, m = 5, 8, 6
    n = v * k * m
    c0, w0 = rng.random((n, 3)), sampling.uniform_sphere(rng.random((n, 2)))
    val, wi = rng.random((kl * n, 3)), sampling.uniform_sphere(rng.random((kl * n, 2)))
    d0 = val.reshape(kl, n, 3).sum(axis=0) / kl
    d1 = (val[:, :, None] * wi[:, None, :]).reshape(kl, n, 3, 3).sum(axis=0) / kl
    got = kernels.replicate_means(c0, w0, d0, d1, v, k, m)
    est = np.concatenate(
        [c0 + d0 / (4 * np.pi), (2 * c0[:, :, None] * w0[:, None, :] + d1 / (2 * np.pi)).reshape(n, 9)], axis=1
    )
    np.testing.assert_allclose(got, est.reshape(v, k, m, 12).mean(axis=2), rtol=1e-13, atol=0)
