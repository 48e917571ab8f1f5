"""The compiled kernels against their numpy oracle (tests/support/numpy_oracle.py) on random inputs.

Tolerances: the kernels evaluate the oracle's formulas in the same order point by point, so
arithmetic on +, -, x, / and sqrt alone (the path loop's bookkeeping, the searches, the BVH's
integer picks) must agree bit for bit; only three things may differ, each by a few ulps:
transcendentals (numba calls libm's sin / cos / atan2, numpy its own SIMD versions: rtol 1e-9
covers the spherical-rectangle chain, where the atan2 of corner products amplifies one ulp by
the rectangle's conditioning near its edge), dot products that numpy sums in another order
(np.einsum / @ against the kernels' x0 y0 + x1 y1 + x2 y2: bounded by a few ulps of the sum of
magnitudes), and x / k against x * (1 / k) (rtol 1e-13).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.support import numpy_oracle as oracle
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.sampler import CELL_AXIS_SHARE, CELL_EPS, LightSampler
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric import kernels, sampling
from usdlightvol.options import SPHERICAL_RECT_MIN_SOLID_ANGLE
from usdlightvol.transport import radiance_cache, trace

RTOL_TRIG = 1e-9  # results that go through sin / cos / atan2 (libm against numpy's SIMD ones)


def _rect(min_solid=SPHERICAL_RECT_MIN_SOLID_ANGLE):
    ex = np.array([0.3, 0.0, 0.1])
    ey = np.cross(np.array([0.0, 1.0, 0.0]), ex / np.linalg.norm(ex)) * 0.2
    return AreaLight(
        "/R",
        np.array([2.0, 3.0, 4.0]),
        centre=np.array([0.1, 1.0, -0.2]),
        ex=ex,
        ey=-ey,
        ez=np.cross(ex, ey),
        shape="rect",
        min_solid_angle=min_solid,
    )


def _receivers(rng, light, n):
    """Near a rect light (spherical sampling), far in front of it (area sampling), behind it
    and on its plane."""
    near = rng.normal(size=(n, 3)) * 0.4 + [0.1, 0.5, -0.2]
    far = light.centre + 15.0 * light.normal + rng.normal(size=(n, 3)) * 0.5
    return np.concatenate([near, far, near + [0, 1.5, 0], [[0.1, 1.0, -0.2], [0.5, 1.0, 0.0]]])


def test_directions_and_lattice():
    rng = np.random.default_rng(1)
    u = rng.random((2000, 2))
    u[0] = 0.5  # the disk's centre
    nrm = sampling.uniform_sphere(rng.random((2000, 2)))
    nrm[1] = [0.0, 0.0, -1.0]  # the basis' branch
    np.testing.assert_allclose(kernels.uniform_sphere(u), sampling.uniform_sphere(u), rtol=RTOL_TRIG, atol=1e-15)
    for got, want in zip(kernels.cosine_hemisphere(u, nrm), oracle.cosine_hemisphere(u, nrm)):
        np.testing.assert_allclose(got, want, rtol=RTOL_TRIG, atol=1e-12)
    u4 = rng.random((300, 4))
    for k, strata in ((2, 1), (4, 64), (3, 7)):
        np.testing.assert_allclose(kernels.lattice(u4, k, strata), oracle.lattice(u4, k, strata), rtol=0, atol=1e-15)


def test_rect_light_sample_pdf_and_hit():
    rng = np.random.default_rng(2)
    light = _rect()
    p = _receivers(rng, light, 400)
    u = rng.random((len(p), 2))
    s = light.sample(p, u)
    want = oracle.rect_sample(light, p, u)
    for got, ref in zip((s.wi, s.dist, s.value, s.pdf), want):
        np.testing.assert_allclose(got, ref, rtol=RTOL_TRIG, atol=1e-12)
    spherical = oracle.rect_solid(light, p)[1]
    assert spherical.sum() > 200 and (~spherical & (s.pdf > 0)).sum() > 200  # both samplers ran
    w = np.where(rng.random((len(p), 1)) < 0.5, s.wi, sampling.uniform_sphere(rng.random((len(p), 2))))
    ref = oracle.rect_pdf(light, p, w)
    np.testing.assert_allclose(light.pdf(p, w), ref, rtol=RTOL_TRIG, atol=1e-12)
    assert (ref > 0).sum() > 300 and (ref == 0).sum() > 200
    t, rad = light.hit(p, w)
    t_ref = oracle.rect_hit(light, p, w)
    np.testing.assert_array_equal(np.isfinite(t), np.isfinite(t_ref))
    np.testing.assert_allclose(t[np.isfinite(t)], t_ref[np.isfinite(t_ref)], rtol=1e-13)
    assert np.all(rad[np.isfinite(t)] == light.radiance) and np.all(rad[~np.isfinite(t)] == 0)


def test_sphere_lights():
    rng = np.random.default_rng(3)
    n = 2000
    p, c, r, u = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.random(n) * 0.8, rng.random((n, 2))
    got = kernels.sphere_sample(p, u, c, r)
    for a, b in zip(got, oracle.sphere_sample(p, u, c, r)):
        np.testing.assert_allclose(a, b, rtol=RTOL_TRIG, atol=1e-12)
    inside = np.linalg.norm(c - p, axis=1) <= r
    assert inside.sum() > 10 and np.all(got[2][inside] == 0)
    w = np.where(rng.random((n, 1)) < 0.5, got[0], sampling.uniform_sphere(rng.random((n, 2))))
    ref = oracle.sphere_pdf(p, w, c, r)
    np.testing.assert_allclose(kernels.sphere_pdf(p, w, c, r), ref, rtol=1e-12)
    assert (ref > 0).sum() > n // 3 and (ref == 0).sum() > n // 4
    # one SphereLight (shaped or not) samples through the same kernel
    light = SphereLight("/S", np.array([1.0, 2.0, 3.0]), centre=c[0], radius=0.3)
    s = light.sample(p, u)
    ref = oracle.sphere_sample(p, u, np.tile(c[0], (n, 1)), np.full(n, 0.3))
    np.testing.assert_allclose(s.wi, ref[0], rtol=RTOL_TRIG, atol=1e-12)
    np.testing.assert_allclose(s.value, light.radiance * ref[2][:, None], rtol=RTOL_TRIG, atol=1e-12)
    np.testing.assert_allclose(light.pdf(p, s.wi), np.where(ref[2] > 0, 1.0 / np.where(ref[2] > 0, ref[2], 1), 0))


def test_pick_tables_and_distribution2d_are_bit_identical():
    rng = np.random.default_rng(4)
    w = rng.random((40, 50)) ** 6
    w[:, 10:20] = 0.0
    w[7] = 0.0
    d = sampling.Distribution2D(w)
    u = np.concatenate([rng.random((5000, 2)), [[0.0, 0.0], [1.0, 1.0], [oracle.TOP] * 2, [-0.1, 1.5]]])
    for got, ref in zip(d.sample(u), oracle.sample_2d(d, u)):
        np.testing.assert_array_equal(got, ref)
    imp = rng.random((30, 25)) ** 4
    imp[:, 3] = 0.0
    imp[5] = 0.0
    tot = imp.sum(axis=1, keepdims=True)
    pmf = np.where(tot > 0, imp / np.where(tot > 0, tot, 1.0), 0.0)
    order = rng.permutation(25)
    cdf = sampling.closed_cdf(pmf[:, order])
    rows, uu = rng.integers(0, 30, 4000), rng.random(4000)
    got = kernels.table_pick(cdf, pmf, order, kernels.table_guide(cdf), rows, uu)
    for a, b in zip(got, oracle.table_pick(cdf, pmf, order, rows, uu)):
        np.testing.assert_array_equal(a, b)


def _sampler(rng):
    ls = [
        SphereLight(f"/S{i}", np.array([1.0, 2.0, 0.5]) * (1 + i % 3), centre=rng.normal(size=3) * 3,
                           radius=0.05 + 0.1 * rng.random())
        for i in range(40)
    ]  # fmt: skip
    for _ in range(5):
        r = _rect()
        r.centre = rng.normal(size=3) * 2
        ls.append(r)
    ls.append(DomeLight("/D", np.ones(3), texture=np.ones((8, 16, 3))))
    ls.append(DistantLight("/Sun", np.array([3.0, 3.0, 3.0]), direction=np.array([0, 1.0, 0])))
    return LightSampler(ls), len(ls)


def test_light_bvh_walks():
    rng = np.random.default_rng(5)
    sampler, nl = _sampler(rng)
    n = 2000
    p = rng.normal(size=(n, 3)) * 2
    nrm = sampling.uniform_sphere(rng.random((n, 2)))
    u = rng.random(n)
    other = rng.integers(0, nl, n)
    for normals in (None, nrm):
        idx, pick = sampler.sample(p, u, normals)
        ref_idx, ref_pick = oracle.tree_sample(sampler, p, u, normals)
        np.testing.assert_array_equal(idx, ref_idx)  # the same branch at every level
        # importances: the kernel's dot products against np.einsum's, then products over levels
        np.testing.assert_allclose(pick, ref_pick, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(sampler.pmf(p, idx, normals), pick, rtol=1e-12)
        ref = oracle.tree_pmf(sampler, p, other, normals)
        np.testing.assert_allclose(sampler.pmf(p, other, normals), ref, rtol=1e-12, atol=1e-300)
        assert (ref == 0).sum() > 0 and (ref > 0).sum() > n // 4


def test_cell_importance():
    rng = np.random.default_rng(6)
    nc, nl, cell = 60, 30, 0.4
    centres = rng.normal(size=(nc, 3)) * 2
    bins = rng.integers(0, 6, nc)
    lc, lr, lw = rng.normal(size=(nl, 3)) * 2, rng.random(nl) * 0.3, rng.random(nl) + 0.1
    ln = sampling.uniform_sphere(rng.random((nl, 2)))
    planar = rng.random(nl) < 0.5
    lc[0] = centres[0]  # a light inside a cell
    args = (centres, bins, cell, lc, lr, lw, ln, planar, CELL_EPS, CELL_AXIS_SHARE)
    ref = oracle.cell_importance(*args)
    np.testing.assert_allclose(kernels.cell_importance(*args), ref, rtol=1e-12, atol=0)
    assert (ref == 0).sum() > 0 and (ref > 0).sum() > nc * nl // 2


def test_surface_hits_roulette_and_scatter():
    rng = np.random.default_rng(7)
    n, nt = 3000, 50
    normals = sampling.uniform_sphere(rng.random((nt, 2)))
    double_sided = rng.random(nt) < 0.3
    o = rng.normal(size=(n, 3)) * 10.0
    d = sampling.uniform_sphere(rng.random((n, 2)))
    prim = np.where(rng.random(n) < 0.2, -1, rng.integers(0, nt, n))
    t = rng.random(n) * 5.0
    err = rng.random(n) * 1e-6
    got = kernels.surface_hits(o, d, prim, t, err, normals, double_sided)
    for a, b in zip(got, oracle.surface_hits(o, d, prim, t, err, normals, double_sided)):
        np.testing.assert_array_equal(a, b)
    assert len(got[0]) > n // 3 and len(got[3]) > n // 10
    beta, albedo, u = rng.random((n, 3)), rng.random((n, 3)) * 0.9, rng.random(n)
    albedo[:10] = 0.0  # dead paths
    for rr in (False, True):
        for a, b in zip(kernels.roulette(beta, albedo, rr, u), oracle.roulette(beta, albedo, rr, u)):
            np.testing.assert_array_equal(a, b)
    acc, ref = np.zeros((10, 3)), np.zeros((10, 3))
    rows, v, s = rng.integers(0, 10, 500), rng.random((500, 3)), rng.random(500)
    kernels.scatter_add(acc, rows, v, s)
    np.add.at(ref, rows, v * s[:, None])
    np.testing.assert_allclose(acc, ref, rtol=1e-13)  # the same terms, summed in another order


@pytest.mark.parametrize("probe", [True, False])
def test_nee_weights(probe):
    rng = np.random.default_rng(8 + probe)
    n = 3000
    ns = None if probe else sampling.uniform_sphere(rng.random((n, 2)))
    wi = sampling.uniform_sphere(rng.random((n, 2)))
    value = rng.random((n, 3)) * (rng.random((n, 1)) < 0.9)
    lpdf = np.where(rng.random(n) < 0.1, np.inf, np.where(rng.random(n) < 0.1, 0.0, rng.random(n) * 10))
    pick = rng.random(n) * (rng.random(n) < 0.95)
    hittable, allowed = rng.random(n) < 0.7, rng.random(n) < 0.9
    args = (ns, wi, value, lpdf, pick, 4.0, hittable, allowed)
    idx, scale = kernels.nee_weights(np.zeros((0, 3)) if probe else ns, *args[1:])
    ref_idx, ref_scale = oracle.nee_weights(*args)
    np.testing.assert_array_equal(idx, ref_idx)
    np.testing.assert_allclose(scale, ref_scale, rtol=1e-14)  # 1/(1 + r^2) against pa^2/(pa^2 + pb^2)
    assert len(idx) > n // 3


@pytest.mark.parametrize("kl", [1, 4])
def test_probe_sums(kl):
    rng = np.random.default_rng(10 + kl)
    v, k, m = 5, 8, 6
    n = v * k * m
    rows = np.repeat(np.arange(v), k * m)
    val, free = rng.random((kl * n, 3)), rng.random((kl * n, 3))
    wi = sampling.uniform_sphere(rng.random((kl * n, 2)))
    known, beta, control = rng.random(kl * n) < 0.5, rng.random(v), rng.random((v, 12))
    got = kernels.probe_direct_sums(val, free, wi, known, beta, rows, control, kl)
    ref = oracle.probe_direct_sums(val, free, wi, known, beta, rows, control, kl)
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
    c0, w0 = rng.random((n, 3)), sampling.uniform_sphere(rng.random((n, 2)))
    np.testing.assert_allclose(
        kernels.replicate_means(c0, w0, *got, v, k, m), oracle.replicate_means(c0, w0, *ref, v, k, m), rtol=1e-13
    )


def test_radiance_cache_lookups_and_adds():
    rng = np.random.default_rng(12)
    cache = radiance_cache.RadianceCache.empty(0.25, np.full(3, -3.0), np.full(3, 3.0), 4)
    p = rng.uniform(-3.0, 3.0, size=(4000, 3))  # inside the key grid
    nrm = sampling.uniform_sphere(rng.random((4000, 2)))
    cache.keys = np.unique(cache.keys_of(p[:2000], nrm[:2000]))
    cache.indirect = rng.random((4, len(cache.keys), 3))
    cell = cache.index_of(cache.keys_of(p, nrm))  # the hash table against the sorted search
    np.testing.assert_array_equal(cell, radiance_cache.find(cache.keys, cache.keys_of(p, nrm)))
    assert np.all(cell[:2000] >= 0) and np.any(cell[2000:] < 0)
    pid = rng.integers(0, 300, len(p))
    beta, albedo = rng.random((len(p), 3)), rng.random((len(p), 3))
    got, ref = np.zeros((300, 3)), np.zeros((300, 3))
    cache.add_to(got, pid, beta, albedo, cell, 16, 8)
    oracle.add_cached(ref, pid, beta, albedo, cell, cache.indirect, 16, 8)
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def _triangles(rng):
    """Triangles at two magnitudes (near the origin, and 40-unit ones 3 km out), two degenerate."""
    verts, tris = [], []
    for centre, size, count in (([0.0, 0.0, 0.0], 1.0, 120), ([3e3, -2e3, 5e2], 40.0, 120)):
        tris.append(np.arange(count * 3).reshape(-1, 3) + sum(len(x) for x in verts))
        verts.append(np.asarray(centre) + rng.normal(size=(count * 3, 3)) * size)
    return np.concatenate(verts), np.concatenate(tris + [np.array([[0, 0, 1], [2, 2, 2]])])


def test_triangle_frames():
    rng = np.random.default_rng(13)
    v, t = _triangles(rng)
    normal, plane, scale, err = kernels.triangle_frames(v, t)
    ref = oracle.triangle_frames(v, t)
    np.testing.assert_allclose(normal, ref[0], rtol=0, atol=1e-15)  # unit vectors: absolute ulps
    mag = np.abs(v[t]).sum(axis=(1, 2))
    assert np.all(np.abs(plane - ref[1]) <= 1e-15 * mag)  # n . v0, summed in another order
    np.testing.assert_array_equal(scale, ref[2])
    np.testing.assert_allclose(err, ref[3], rtol=1e-12, atol=1e-300)
    assert np.all(normal[-2:] == 0) and np.all(err[-2:] == 0) and err.max() > 0


@pytest.mark.parametrize("seed", [14, 15])
def test_closest_hits_and_shadow_lengths(seed):
    rng = np.random.default_rng(seed)
    v, t = _triangles(rng)
    tracer = trace.Tracer(v, t)
    n = 4000
    o = np.concatenate([rng.normal(size=(n // 2, 3)) * 2.0, [3e3, -2e3, 5e2] + rng.normal(size=(n // 2, 3)) * 60.0])
    d = sampling.uniform_sphere(rng.random((n, 2)))
    res = tracer._scene.run(o.astype(np.float32), d.astype(np.float32), output=True)
    frames = (tracer._normal, tracer._plane, tracer._scale, tracer.triangle_error)
    raw = (res["primID"], res["tfar"], res["u"], res["v"])
    got = kernels.closest_hits(o, d, *raw, *frames)
    ref = oracle.closest_hits(o, d, *raw, *frames)
    for i in (0, 1, 3, 4, 5):  # hit, prim, err, u, v
        np.testing.assert_array_equal(got[i], ref[i])
    h = got[0]
    assert h.sum() > n // 4 and (~h).sum() > n // 10
    assert np.all(np.isinf(got[2][~h]) & np.isinf(ref[2][~h]))
    mag = np.abs(o[h]).sum(axis=1) + got[2][h] + tracer._scale[got[1][h]]
    assert np.all(np.abs(got[2][h] - ref[2][h]) <= 1e-14 * mag)  # n . o summed in another order
    tmax = np.where(rng.random(n) < 0.1, np.inf, rng.random(n) * 50.0)
    tmax[:5] = 0.0  # too short to trace
    for a, b in zip(kernels.shadow_lengths(o, tmax, float(trace.FAR)), oracle.shadow_lengths(o, tmax, trace.FAR)):
        np.testing.assert_array_equal(a, b)


def test_float_error_constant_is_the_tracers():
    assert kernels.FLOAT_ERROR == trace.FLOAT_ERROR


def test_rect_sample_reuses_nothing_across_distinct_points():
    """rect_sample keeps its set-up while consecutive points repeat: repeated points (one probe's
    samples) and the same points shuffled give the same samples."""
    rng = np.random.default_rng(16)
    light = _rect()
    p = np.repeat(_receivers(rng, light, 50), 8, axis=0)
    u = rng.random((len(p), 2))
    perm = rng.permutation(len(p))
    a = kernels.rect_sample(p, u, light.centre, light.ex, light.ey, SPHERICAL_RECT_MIN_SOLID_ANGLE)
    b = kernels.rect_sample(p[perm], u[perm], light.centre, light.ex, light.ey, SPHERICAL_RECT_MIN_SOLID_ANGLE)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[perm], y)
