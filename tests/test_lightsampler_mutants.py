"""Exact pick probabilities of lightsampler.LightSampler against the BVH its docstring defines,
written out again here for a three-light tree (a rect, a sphere and a point light, plus a sun
and a constant dome), with and without receiver normals, in both code paths (the compiled
kernels and the numpy code beside them); the probe tables against each light's own
importance; LightSet's packed spheres against each light."""
import numpy as np
import pytest
from scipy import stats

from usdlightvol import kernels
from usdlightvol.lights import AreaLight, DistantLight, DomeLight, PointLight, SphereLight
from usdlightvol.lightsampler import LightSampler, LightSet, PickTable

MODES = [False, True] if kernels.COMPILED else [False]


@pytest.fixture(params=MODES, ids=lambda m: "compiled" if m else "numpy")
def mode(request):
    saved = kernels.ENABLED
    kernels.ENABLED = request.param
    yield request.param
    kernels.ENABLED = saved


def _lights():
    rect = AreaLight("/R", np.array([2.0, 2.0, 2.0]), centre=np.array([0.5, 3.0, 0.2]), ex=np.array([0.4, 0, 0]),
                     ey=np.array([0, 0, 0.3]), shape="rect")                 # emits along -(ex x ey) = +Y
    sphere = SphereLight("/A", np.array([1.0, 2.0, 3.0]), centre=np.array([-2.0, 0.0, 0.0]), radius=0.3)
    point = PointLight("/P", np.array([4.0, 4.0, 4.0]), position=np.array([2.0, 1.0, 0.0]), min_distance=0.01)
    sun = DistantLight("/Sun", np.array([1.0, 0.5, 0.5]), direction=np.array([0, 1.0, 0]), angle=0.0)
    dome = DomeLight("/Dome", np.ones(3))                                      # constant: not light-sampled
    return [rect, sphere, point, sun, dome]


# the tree the build makes: split on x (the widest spread of centres): the sphere alone | (the
# point and the rect, split on y: the point below, the rect above)
W = np.array([6.0 * 0.48 * np.pi / np.pi,                    # rect: flux / pi (one-sided planar)
              6.0 * 4 * np.pi ** 2 * 0.09 / (4 * np.pi),     # sphere: flux / 4 pi
              12.0 * 4 * np.pi / (4 * np.pi)])                # point: flux / 4 pi
C = np.array([[0.5, 3.0, 0.2], [-2.0, 0.0, 0.0], [2.0, 1.0, 0.0]])
R = np.array([0.7, 0.3, 0.01])                               # rect: |ex| + |ey|
SUN_W = 2.0


def _node(ids):
    lo = (C[ids] - R[ids, None]).min(axis=0)
    hi = (C[ids] + R[ids, None]).max(axis=0)
    c = 0.5 * (lo + hi)
    return c, float(np.max(np.linalg.norm(C[ids] - c, axis=1) + R[ids])), float(W[ids].sum())


def _importance(node, p, n=None, planar_normal=None):
    c, r, w = node
    dv = c - p
    d2 = dv @ dv
    imp = w / max(d2, r * r, 1e-12)
    if n is not None:
        dist = np.sqrt(d2)
        if dist > r:
            cos_t = np.clip(dv @ n / dist, -1, 1)
            sin_b = min(r / dist, 1.0)
            cos_b = np.sqrt(1 - sin_b ** 2)
            sin_t = np.sqrt(max(1 - cos_t ** 2, 0.0))
            bound = 1.0 if cos_t >= cos_b else cos_t * cos_b + sin_t * sin_b
            imp *= min(max(bound, 0.0), 1.0)
    if planar_normal is not None and dv @ planar_normal >= 0:
        imp = 0.0
    return imp


def _split(a, b):
    s = a + b
    return (a / s, b / s) if s > 0 else (0.0, 0.0)       # both zero: the walk stops (pmf 0)


def _expected_pmf(p, n=None):
    """(5,) pick probabilities: [rect, sphere, point, sun, dome]."""
    up = np.array([0.0, 1.0, 0.0])
    root = _importance(_node([0, 1, 2]), p, n)
    pt, psun = root / (root + SUN_W), SUN_W / (root + SUN_W)
    sphere = _importance(_node([1]), p, n)
    inner = _importance(_node([0, 2]), p, n)
    left, right = _split(sphere, inner)
    point = _importance(_node([2]), p, n)
    rect = _importance(_node([0]), p, n, planar_normal=up)
    below, above = _split(point, rect)
    return np.array([pt * right * above, pt * left, pt * right * below, psun, 0.0])


POINTS = np.array([[0.0, 5.0, 0.0],      # above the rect (its front)
                   [0.0, 0.0, 1.0],      # below it: behind
                   [-2.0, 0.1, 0.0],     # inside the sphere's bound: importance W / r^2
                   [2.0, 1.0, 0.005]])   # within the point light's min_distance
NORMALS = np.array([[0.0, -1.0, 0.0], [0.6, 0.8, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("with_normal", [False, True])
def test_tree_and_pmf_by_hand(mode, with_normal):
    lights = _lights()
    sampler = LightSampler(lights)
    assert sampler.order.tolist() == [1, 2, 0, 3, 4]        # tree order (sphere, point, rect), then the rest
    assert sampler.leaf_node.tolist() == [4, 1, 3, -1, -1]
    assert sampler.inf_ids.tolist() == [3] and np.allclose(sampler.inf_weight, [SUN_W])
    for p, n in zip(POINTS, NORMALS):
        nrm = n if with_normal else None
        expect = _expected_pmf(p, nrm)
        got = sampler.pmf(np.tile(p, (5, 1)), np.arange(5), None if nrm is None else np.tile(nrm, (5, 1)))
        assert np.allclose(got, expect, rtol=1e-12, atol=1e-300), (p, got, expect)
    # behind the rect its pmf is exactly 0, and so is the dome's everywhere
    assert _expected_pmf(POINTS[1])[0] == 0.0


@pytest.mark.parametrize("with_normal", [False, True])
def test_sample_picks_with_the_pmf_it_reports(mode, with_normal):
    sampler = LightSampler(_lights())
    n = 60_000
    for p, nrm in zip(POINTS, NORMALS):
        nn = np.tile(nrm, (n, 1)) if with_normal else None
        expect = _expected_pmf(p, nrm if with_normal else None)
        idx, pmf = sampler.sample(np.tile(p, (n, 1)), np.random.default_rng(3).random(n), nn)
        none = pmf == 0
        assert none.mean() == pytest.approx(1.0 - expect.sum(), abs=0.01)
        assert np.allclose(pmf[~none], expect[idx[~none]], rtol=1e-12)
        counts = np.bincount(idx[~none], minlength=5)
        keep = expect * n > 5
        assert counts[~keep].sum() == 0
        chi2 = ((counts[keep] - expect[keep] * n) ** 2 / (expect[keep] * n)).sum()
        assert stats.chi2.sf(chi2, keep.sum() - 1) > 1e-3


def test_sample_maps_sorted_numbers_to_the_pick_order(mode):
    """u in [0, P(sun)) picks the sun (infinite lights first), the rest walks the tree left to
    right: sorted numbers give the lights in tree order, in runs of their pmf x n."""
    sampler = LightSampler(_lights())
    p = POINTS[0]
    expect = _expected_pmf(p)
    n = 20_000
    u = (np.arange(n) + 0.5) / n
    idx, pmf = sampler.sample(np.tile(p, (n, 1)), u)
    runs = [3, 1, 2, 0]                                          # sun, then the tree's leaves left to right
    edges = np.concatenate([[0], np.cumsum(expect[runs])]) * n
    for j, li in enumerate(runs):
        inside = (np.arange(n) + 0.5 > edges[j] + 1) & (np.arange(n) + 0.5 < edges[j + 1] - 1)
        assert np.all(idx[inside] == li) and np.allclose(pmf[inside], expect[li], rtol=1e-12)


def test_one_sampled_light_is_always_picked_and_no_light_never(mode):
    lights = [SphereLight("/A", np.ones(3), centre=np.array([1.0, 0, 0]), radius=0.2), DomeLight("/Dome", np.ones(3))]
    sampler = LightSampler(lights)
    p = np.array([[0.0, 0, 0], [5.0, 5.0, 5.0]])
    idx, pmf = sampler.sample(p, np.array([0.1, 0.9]))
    assert idx.tolist() == [0, 0] and pmf.tolist() == [1.0, 1.0]
    assert sampler.pmf(p, np.array([0, 1])).tolist() == [1.0, 0.0]
    assert sampler.table(p).table.tolist() == [[1.0, 0.0], [1.0, 0.0]]
    empty = LightSampler([])
    idx, pmf = empty.sample(p, np.array([0.1, 0.9]))
    assert pmf.tolist() == [0.0, 0.0]
    only_dome = LightSampler([DomeLight("/Dome", np.ones(3))])
    assert only_dome.sample(p, np.array([0.1, 0.9]))[1].tolist() == [0.0, 0.0]
    assert only_dome.pmf(p, np.array([0, 0])).tolist() == [0.0, 0.0]


def test_infinite_lights_alone_split_by_their_weights(mode):
    sun = DistantLight("/Sun", np.array([1.0, 1.0, 1.0]), direction=np.array([0, 1.0, 0]), angle=0.0)
    sun2 = DistantLight("/Sun2", np.array([1.0, 0.0, 0.0]), direction=np.array([1.0, 0, 0]), angle=0.0)
    sampler = LightSampler([sun, sun2])
    p = np.zeros((4, 3))
    assert np.allclose(sampler.pmf(p, np.array([0, 1, 0, 1])), [0.75, 0.25, 0.75, 0.25], rtol=1e-15)
    idx, pmf = sampler.sample(p, np.array([0.1, 0.74, 0.76, 0.99]))
    assert idx.tolist() == [0, 0, 1, 1] and np.allclose(pmf, [0.75, 0.75, 0.25, 0.25], rtol=1e-15)


def test_probe_table_is_each_lights_own_importance(mode):
    sampler = LightSampler(_lights())
    table = sampler.table(POINTS)
    up = np.array([0.0, 1.0, 0.0])
    for row, p in enumerate(POINTS):
        imp = np.array([_importance(_node([0]), p, planar_normal=up), _importance(_node([1]), p),
                        _importance(_node([2]), p), SUN_W, 0.0])
        assert np.allclose(table.table[row], imp / imp.sum(), rtol=1e-12, atol=0)
    # stratified numbers run through the lights in the sampler's order
    n = 10_000
    u = (np.arange(n) + 0.5) / n
    idx, pmf = table.sample(np.zeros(n, np.int64), u)
    cdf = np.cumsum(table.table[0, sampler.order])
    expect = sampler.order[np.minimum(np.searchsorted(cdf, u, side="right"), 4)]
    assert np.array_equal(idx, expect) and np.array_equal(pmf, table.table[0, idx])
    assert np.array_equal(table.pmf(np.array([1, 2]), np.array([1, 3])), table.table[[1, 2], [1, 3]])


def test_pick_table_rows_without_importance_pick_nothing(mode):
    imp = np.array([[0.0, 0.0, 0.0], [1.0, 3.0, 0.0], [np.nan, 2.0, -1.0]])
    table = PickTable(imp, np.array([2, 0, 1]))
    assert table.table.tolist() == [[0.0, 0.0, 0.0], [0.25, 0.75, 0.0], [0.0, 1.0, 0.0]]
    idx, pmf = table.sample(np.array([0, 0, 1, 1, 1, 2]), np.array([0.0, 0.99, 0.1, 0.3, 0.9999, 0.5]))
    assert pmf.tolist() == [0.0, 0.0, 0.25, 0.75, 0.75, 1.0]
    assert idx[2:].tolist() == [0, 1, 1, 1]
    plain = PickTable(np.array([[1.0, 1.0]]))
    assert plain.order.tolist() == [0, 1]
    assert plain.sample(np.array([0, 0]), np.array([0.25, 0.75]))[0].tolist() == [0, 1]


def _spheres():
    return [SphereLight(f"/S{i}", np.array([1.0 + i, 2.0, 0.5]), centre=np.array([0.4 * i - 1.0, 1.0, 0.3 * i]),
                        radius=0.1 + 0.05 * i) for i in range(5)]


@pytest.mark.parametrize("extra", [False, True])
def test_lightset_packed_spheres_and_points_against_each_light(mode, extra):
    """All spheres (the compiled path has one kernel for that) or spheres, points and a rect."""
    lights = _spheres()
    if extra:
        lights += [PointLight("/P", np.array([3.0, 2.0, 1.0]), position=np.array([0.5, -0.5, 0.5]), min_distance=0.02),
                   _lights()[0]]
    ls = LightSet(lights)
    assert ls.all_spheres == (not extra)
    n = 3000
    rng = np.random.default_rng(8)
    idx = rng.integers(0, len(lights), n)
    p = rng.uniform(-1.5, 1.5, (n, 3))
    u = rng.random((n, 2))
    s = ls.sample(idx, p, u)
    pdf = ls.pdf(idx, p, s.wi)
    t, rad = ls.hit(idx, p, s.wi)
    for i, light in enumerate(lights):
        sel = idx == i
        ref = light.sample(p[sel], u[sel])
        assert np.allclose(s.wi[sel], ref.wi, rtol=1e-9, atol=1e-12)
        assert np.allclose(s.dist[sel], ref.dist, rtol=1e-9)
        assert np.allclose(s.value[sel], ref.value, rtol=1e-9, atol=1e-12)
        assert np.allclose(s.pdf[sel], ref.pdf, rtol=1e-9)
        assert np.allclose(pdf[sel], light.pdf(p[sel], s.wi[sel]), rtol=1e-9)
        tr, rr = light.hit(p[sel], s.wi[sel])
        assert np.array_equal(np.isfinite(t[sel]), np.isfinite(tr))
        assert np.allclose(t[sel][np.isfinite(tr)], tr[np.isfinite(tr)], rtol=1e-9) and np.array_equal(rad[sel], rr)


def test_lightset_of_one_light(mode):
    p = np.array([[0.0, 0.0, 0.0], [0.1, -0.2, 0.3]])
    u = np.array([[0.2, 0.7], [0.9, 0.1]])
    for light in (_spheres()[2], _lights()[0], _lights()[2]):
        ls = LightSet([light])
        s, ref = ls.sample(np.zeros(2, np.int64), p, u), light.sample(p, u)
        assert np.allclose(s.wi, ref.wi) and np.allclose(s.value, ref.value) and np.array_equal(s.pdf, ref.pdf)
        assert np.array_equal(ls.pdf(np.zeros(2, np.int64), p, s.wi), light.pdf(p, s.wi))
        t, rad = ls.hit(np.zeros(2, np.int64), p, s.wi)
        tr, rr = light.hit(p, s.wi)
        assert np.array_equal(t, tr) and np.array_equal(rad, rr)
    assert len(LightSet([])) == 0 and LightSet([]).radiance.shape == (0, 3) and not LightSet([]).all_spheres
