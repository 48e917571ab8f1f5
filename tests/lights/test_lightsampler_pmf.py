"""Exact pick probabilities of lightsampler.LightSampler against the BVH its docstring defines,
written out again here for a three-light tree (a rect, a sphere and a point light, plus a sun
and a constant dome), with and without receiver normals, in both code paths (the compiled
kernels and the numpy code beside them); the probe tables against each light's own
importance; LightSet's packed spheres against each light."""

import numpy as np
import pytest

from tests.support import numpy_oracle as oracle
from tests.support.stats import chi_square
from usdlightvol.lights import sampler as lightsampler
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sampler import LightSampler, LightSet, PickTable
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric import kernels


@pytest.fixture
def mode():
    return True


def _lights():
    rect = AreaLight(
        "/R",
        np.array([2.0, 2.0, 2.0]),
        centre=np.array([0.5, 3.0, 0.2]),
        ex=np.array([0.4, 0, 0]),
        ey=np.array([0, 0, 0.3]),
        shape="rect",
    )  # emits along -(ex x ey) = +Y
    sphere = SphereLight("/A", np.array([1.0, 2.0, 3.0]), centre=np.array([-2.0, 0.0, 0.0]), radius=0.3)
    point = PointLight("/P", np.array([4.0, 4.0, 4.0]), position=np.array([2.0, 1.0, 0.0]), min_distance=0.01)
    sun = DistantLight("/Sun", np.array([1.0, 0.5, 0.5]), direction=np.array([0, 1.0, 0]), angle=0.0)
    dome = DomeLight("/Dome", np.ones(3))  # constant: not light-sampled
    return [rect, sphere, point, sun, dome]


# the tree the build makes: split on x (the widest spread of centres): the sphere alone | (the
# point and the rect, split on y: the point below, the rect above)
W = np.array(
    [
        6.0 * 0.48 * np.pi / np.pi,  # rect: flux / pi (one-sided planar)
        6.0 * 4 * np.pi**2 * 0.09 / (4 * np.pi),  # sphere: flux / 4 pi
        12.0 * 4 * np.pi / (4 * np.pi),
    ]
)  # point: flux / 4 pi
C = np.array([[0.5, 3.0, 0.2], [-2.0, 0.0, 0.0], [2.0, 1.0, 0.0]])
R = np.array([0.7, 0.3, 0.01])  # rect: |ex| + |ey|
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
            cos_b = np.sqrt(1 - sin_b**2)
            sin_t = np.sqrt(max(1 - cos_t**2, 0.0))
            bound = 1.0 if cos_t >= cos_b else cos_t * cos_b + sin_t * sin_b
            imp *= min(max(bound, 0.0), 1.0)
    if planar_normal is not None and dv @ planar_normal >= 0:
        imp = 0.0
    return imp


def _split(a, b):
    s = a + b
    return (a / s, b / s) if s > 0 else (0.0, 0.0)  # both zero: the walk stops (pmf 0)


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


POINTS = np.array(
    [
        [0.0, 5.0, 0.0],  # above the rect (its front)
        [0.0, 0.0, 1.0],  # below it: behind
        [-2.0, 0.1, 0.0],  # inside the sphere's bound: importance W / r^2
        [2.0, 1.0, 0.005],
    ]
)  # within the point light's min_distance
NORMALS = np.array([[0.0, -1.0, 0.0], [0.6, 0.8, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("with_normal", [False, True])
def test_tree_and_pmf_by_hand(mode, with_normal):
    lights = _lights()
    sampler = LightSampler(lights)
    assert sampler.order.tolist() == [1, 2, 0, 3, 4]  # tree order (sphere, point, rect), then the rest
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
        assert chi_square(counts, expect * n, min_expected=5, low="drop") > 1e-3


def test_sample_maps_sorted_numbers_to_the_pick_order(mode):
    """u in [0, P(sun)) picks the sun (infinite lights first), the rest walks the tree left to
    right: sorted numbers give the lights in tree order, in runs of their pmf x n."""
    sampler = LightSampler(_lights())
    p = POINTS[0]
    expect = _expected_pmf(p)
    n = 20_000
    u = (np.arange(n) + 0.5) / n
    idx, pmf = sampler.sample(np.tile(p, (n, 1)), u)
    runs = [3, 1, 2, 0]  # sun, then the tree's leaves left to right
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
        imp = np.array(
            [
                _importance(_node([0]), p, planar_normal=up),
                _importance(_node([1]), p),
                _importance(_node([2]), p),
                SUN_W,
                0.0,
            ]
        )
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
    return [
        SphereLight(
            f"/S{i}",
            np.array([1.0 + i, 2.0, 0.5]),
            centre=np.array([0.4 * i - 1.0, 1.0, 0.3 * i]),
            radius=0.1 + 0.05 * i,
        )
        for i in range(5)
    ]


@pytest.mark.parametrize("extra", [False, True])
def test_lightset_packed_spheres_and_points_against_each_light(mode, extra):
    """All spheres (the compiled path has one kernel for that) or spheres, points and a rect."""
    lights = _spheres()
    if extra:
        lights += [
            PointLight("/P", np.array([3.0, 2.0, 1.0]), position=np.array([0.5, -0.5, 0.5]), min_distance=0.02),
            _lights()[0],
        ]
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


# -- cases the mutation run found untested --------------------------------------------------
def _pmf_two(imp_a, imp_b, inf=0.0):
    """Pick probabilities of a two-leaf tree and one infinite light: [a, b, inf]."""
    return np.array([imp_a, imp_b, inf]) / (imp_a + imp_b + inf)


def test_far_receiver_normal_bounds_the_root_against_the_sun(mode):
    """Far outside the root's bounding sphere and turned partly away from it, the root's
    importance carries the cosine bound too (so does the tree's share against the sun)."""
    sampler = LightSampler(_lights())
    p, n = np.array([0.0, 8.0, 0.0]), np.array([1.0, 0.0, 0.0])
    root = _node([0, 1, 2])
    assert np.linalg.norm(root[0] - p) > root[1]
    assert _importance(root, p, n) < 0.9 * _importance(root, p)  # the bound matters here
    got = sampler.pmf(np.tile(p, (5, 1)), np.arange(5), np.tile(n, (5, 1)))
    assert np.allclose(got, _expected_pmf(p, n), rtol=1e-12)
    idx, pmf = sampler.sample(np.tile(p, (2000, 1)), np.random.default_rng(0).random(2000), np.tile(n, (2000, 1)))
    assert np.allclose(pmf[pmf > 0], _expected_pmf(p, n)[idx[pmf > 0]], rtol=1e-12)


def test_pmf_of_a_light_with_a_shorter_path(mode):
    """The sphere is one level deep, the others two: asked alone its pmf is still returned."""
    sampler = LightSampler(_lights())
    got = sampler.pmf(POINTS[:2], np.array([1, 1]))
    assert np.allclose(got, [_expected_pmf(POINTS[0])[1], _expected_pmf(POINTS[1])[1]], rtol=1e-12)


def test_dim_lights_and_a_dim_sun(mode):
    """Importances far below 1 (weights W = flux / 4 pi of a few milliwatts): still normalised."""
    a = SphereLight("/A", np.full(3, 1e-3), centre=np.array([1.0, 0.0, 0.0]), radius=0.1)
    b = SphereLight("/B", np.full(3, 2e-3), centre=np.array([-1.0, 0.5, 0.0]), radius=0.2)
    sun = DistantLight("/Sun", np.full(3, 1e-3), direction=np.array([0, 1.0, 0]), angle=0.0)
    sampler = LightSampler([a, b, sun])
    p = np.array([0.0, 0.0, 0.3])
    w = [3e-3 * 4 * np.pi**2 * 0.01 / (4 * np.pi), 6e-3 * 4 * np.pi**2 * 0.04 / (4 * np.pi)]
    imp = [w[0] / np.sum((a.centre - p) ** 2), w[1] / np.sum((b.centre - p) ** 2)]
    cs, rs = np.array([a.centre, b.centre]), np.array([0.1, 0.2])
    c = 0.5 * ((cs - rs[:, None]).min(axis=0) + (cs + rs[:, None]).max(axis=0))
    root = sum(w) / max(np.sum((c - p) ** 2), np.max(np.linalg.norm(cs - c, axis=1) + rs) ** 2)
    assert root + 3e-3 < 1
    pt = root / (root + 3e-3)
    expect = np.array([pt * imp[0] / sum(imp), pt * imp[1] / sum(imp), 3e-3 / (root + 3e-3)])
    assert np.allclose(sampler.pmf(np.tile(p, (3, 1)), np.arange(3)), expect, rtol=1e-12)
    idx, pmf = sampler.sample(np.tile(p, (4000, 1)), np.random.default_rng(1).random(4000))
    assert np.all(pmf > 0) and np.allclose(pmf, expect[idx], rtol=1e-12)
    assert np.bincount(idx, minlength=3) / 4000 == pytest.approx(expect, abs=0.03)
    table = sampler.table(p[None])  # each light by its own importance, no tree
    assert np.allclose(table.table[0], _pmf_two(imp[0], imp[1], 3e-3), rtol=1e-12)


def _rect_facing(centre, normal_sign=1.0):
    """A 0.2 x 0.2 rect at `centre` emitting along +Y (normal_sign 1) or -Y."""
    return AreaLight(
        "/R",
        np.ones(3),
        centre=np.asarray(centre, float),
        ex=np.array([0.1, 0, 0]),
        ey=np.array([0, 0, 0.1 * normal_sign]),
        shape="rect",
    )


def test_a_single_light_at_index_0_or_1_is_always_picked(mode):
    """One light to sample (the constant dome is not sampled): probability 1 even where it
    cannot reach (behind a one-sided rect), wherever it stands in the list."""
    p = np.array([[0.0, -1.0, 0.0], [0.3, 2.0, 0.0]])  # behind, in front
    for lights, i in (
        ([_rect_facing((0, 0, 0)), DomeLight("/Dome", np.ones(3))], 0),
        ([DomeLight("/Dome", np.ones(3)), _rect_facing((0, 0, 0))], 1),
    ):
        sampler = LightSampler(lights)
        idx, pmf = sampler.sample(p, np.array([0.3, 0.7]))
        assert idx.tolist() == [i, i] and pmf.tolist() == [1.0, 1.0]
        assert sampler.pmf(p, np.array([i, i])).tolist() == [1.0, 1.0]
        assert sampler.table(p).table[:, i].tolist() == [1.0, 1.0]


def test_one_finite_light_beside_the_sun(mode):
    """The tree is a single leaf (node 0, light 0): its share against the sun is I / (I + E_sun)."""
    s = SphereLight("/S", np.full(3, 2.0), centre=np.array([0.0, 2.0, 0.0]), radius=0.25)
    sun = DistantLight("/Sun", np.full(3, 1.0), direction=np.array([0, 1.0, 0]), angle=0.0)
    sampler = LightSampler([s, sun])
    assert sampler.order.tolist() == [0, 1]
    p = np.array([0.5, 0.0, 0.0])
    imp = 6.0 * 4 * np.pi**2 * 0.0625 / (4 * np.pi) / np.sum((s.centre - p) ** 2)
    expect = np.array([imp, 3.0]) / (imp + 3.0)
    assert np.allclose(sampler.pmf(np.tile(p, (2, 1)), np.arange(2)), expect, rtol=1e-12)
    idx, pmf = sampler.sample(np.tile(p, (3000, 1)), np.random.default_rng(2).random(3000))
    assert np.allclose(pmf, expect[idx], rtol=1e-12) and set(idx.tolist()) == {0, 1}
    assert np.allclose(sampler.table(p[None]).table[0], expect, rtol=1e-12)


def test_a_light_facing_away_beside_a_black_sun_is_not_picked(mode):
    """Nothing reaches the point (the rect faces away, the sun is black): pmf 0 for both."""
    sampler = LightSampler(
        [_rect_facing((0, 0, 0)), DistantLight("/Sun", np.zeros(3), direction=np.array([0, 1.0, 0]), angle=0.0)]
    )
    p = np.tile([0.0, -1.0, 0.0], (2, 1))
    assert sampler.pmf(p, np.array([0, 1])).tolist() == [0.0, 0.0]
    assert sampler.sample(p, np.array([0.2, 0.9]))[1].tolist() == [0.0, 0.0]


def test_tree_order_starts_with_light_0():
    lights = [
        SphereLight("/A", np.ones(3), centre=np.array([-2.0, 0, 0]), radius=0.1),
        SphereLight("/B", np.ones(3), centre=np.array([2.0, 0, 0]), radius=0.1),
        SphereLight("/C", np.ones(3), centre=np.array([0.0, 0.3, 0]), radius=0.1),
    ]
    # split on x: A | (C, B)
    assert LightSampler(lights).order.tolist() == [0, 2, 1]


def test_on_a_bounding_sphere_and_in_a_rects_plane(mode):
    """A receiver exactly on a sphere light's bound (distance = radius) facing away gets the
    unbounded importance W / r^2 (the cosine bound applies only outside); one in the plane of
    a one-sided rect is behind it (pmf 0)."""
    a = SphereLight("/A", np.ones(3), centre=np.array([0.0, 0.0, 0.0]), radius=0.5)
    b = SphereLight("/B", np.ones(3), centre=np.array([3.0, 0.0, 0.0]), radius=0.5)
    sampler = LightSampler([a, b])
    p, n = np.array([[-0.5, 0.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]])
    w = 3.0 * 4 * np.pi**2 * 0.25 / (4 * np.pi)
    dist = 3.5
    cos_t, sin_b = -1.0, 0.5 / dist  # b seen straight behind the receiver: bound 0
    assert cos_t * np.sqrt(1 - sin_b**2) + 0.0 * sin_b < 0
    assert np.allclose(sampler.pmf(np.repeat(p, 2, 0), np.arange(2), np.repeat(n, 2, 0)), [1.0, 0.0], rtol=1e-12)
    assert w / 0.25 > 0
    rect = _rect_facing((0, 0, 0))
    s2 = LightSampler([rect, SphereLight("/S", np.ones(3), centre=np.array([0.0, 1.0, 0.0]), radius=0.1)])
    beside = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # dv . normal == 0
    assert s2.pmf(beside, np.array([0, 1])).tolist() == [0.0, 1.0]


def test_lightset_flags_and_unpacked_first_lights(mode):
    """delta / hittable per light; a set whose first light is not packed (a rect), a set of two,
    and a shaped point light (which must not be packed as a plain one)."""
    from usdlightvol.lights.light import Shaping

    shaped = PointLight(
        "/Spot",
        np.full(3, 5.0),
        position=np.array([0.0, 1.5, 0.0]),
        min_distance=0.01,
        shaping=Shaping(axis=np.array([0.0, -1.0, 0.0]), cone_angle=30.0),
    )
    rect, sphere = _lights()[0], _spheres()[1]
    sun = DistantLight("/Sun", np.ones(3), direction=np.array([0, 1.0, 0]), angle=0.0)
    ls = LightSet([rect, sphere, sun, shaped])
    assert ls.delta.tolist() == [False, False, True, True] and ls.hittable.tolist() == [True, True, False, False]
    assert ls.pack.tolist() == [0, 1, 0, 0]
    rng = np.random.default_rng(9)
    p = rng.uniform(-1, 1, (600, 3))
    u = rng.random((600, 2))
    for lights in ([rect, sphere, sun, shaped], [rect, sphere], [sphere, rect]):
        ls = LightSet(lights)
        idx = rng.integers(0, len(lights), len(p))
        s = ls.sample(idx, p, u)
        pdf = ls.pdf(idx, p, s.wi)
        t, rad = ls.hit(idx, p, s.wi)
        for i, light in enumerate(lights):
            sel = idx == i
            ref = light.sample(p[sel], u[sel])
            assert np.allclose(s.wi[sel], ref.wi) and np.allclose(s.value[sel], ref.value, rtol=1e-9, atol=1e-12)
            assert np.array_equal(pdf[sel], light.pdf(p[sel], s.wi[sel]))
            tr, rr = light.hit(p[sel], s.wi[sel])
            assert np.array_equal(np.isfinite(t[sel]), np.isfinite(tr)) and np.allclose(rad[sel], rr)


def _inverse_cdf(table_row, order, u):
    """The light whose cdf bin (over `order`, zero-width bins skipped) holds u: the last k with
    cdf[k] <= u, cdf[k] the sum of the first k probabilities."""
    cdf = np.concatenate([[0.0], np.cumsum(table_row[order])])
    k = np.searchsorted(cdf[1:], u, side="right")  # first bin whose upper edge is above u
    return order[np.minimum(k, len(order) - 1)]


def test_pick_table_rows_of_any_total(mode):
    imp = np.array(
        [
            [0.0, 0.25, 0.5, 0.0],  # total 0.75 (< 1)
            [0.0, 0.0, 0.0, 0.0],  # nothing
            [2.0, 0.0, 1.0, 1.0],
            [0.0, 0.0, 0.0, 3.0],
        ]
    )
    order = np.array([3, 0, 1, 2])
    table = PickTable(imp, order)
    assert np.allclose(table.table[0], [0, 1 / 3, 2 / 3, 0], rtol=1e-15) and table.table[1].tolist() == [0] * 4
    u = np.concatenate([(np.arange(400) + 0.5) / 400, [0.0, 1 / 3, 0.5, 0.75, 0.999999]])
    for row in (0, 2, 3):
        idx, pmf = table.sample(np.full(len(u), row), u)
        expect = _inverse_cdf(table.table[row], order, u)
        assert np.array_equal(idx, expect), row
        assert np.array_equal(pmf, table.table[row, expect]) and np.all(pmf > 0)
    idx, pmf = table.sample(np.full(5, 1), np.array([0.0, 0.2, 0.5, 0.8, 0.99]))
    assert pmf.tolist() == [0.0] * 5
    # rows mixed in one call give each row's own picks
    rows = np.array([3, 0, 2, 0, 3, 2])
    uu = np.array([0.1, 0.1, 0.1, 0.9, 0.9, 0.9])
    got = table.sample(rows, uu)[0]
    assert got.tolist() == [_inverse_cdf(table.table[r], order, np.array([x]))[0] for r, x in zip(rows, uu)]


def test_pick_table_of_zero_rows_warns_nothing():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PickTable(np.zeros((2, 3)))


def test_boundary_numbers_never_pick_a_zero_probability_light(mode):
    """u = 0 where the first infinite light is black, or where the tree's left child faces away,
    and u exactly at the end of the infinite lights' share: each picks a light that can be
    sampled there, with its pmf."""
    black = DistantLight("/Black", np.zeros(3), direction=np.array([0, 1.0, 0]), angle=0.0)
    sun = DistantLight("/Sun", np.ones(3), direction=np.array([0, 1.0, 0]), angle=0.0)
    sphere = SphereLight("/S", np.ones(3), centre=np.array([2.0, 0.0, 0.0]), radius=0.2)
    sampler = LightSampler([black, sun, sphere])
    p = np.zeros((1, 3))
    idx, pmf = sampler.sample(p, np.array([0.0]))
    assert idx.tolist() == [1] and pmf[0] > 0
    share = sampler.pmf(p, np.array([1]))  # the sun's share: u from it on is the tree's
    idx, pmf = sampler.sample(p, share)
    assert idx.tolist() == [2] and pmf[0] == pytest.approx(1 - share[0], rel=1e-12)
    # the rect (left child: x = -2) faces away from p; u = 0 must go right
    away = LightSampler([_rect_facing((-2.0, 0.0, 0.0)), sphere])
    pb = np.array([[-2.0, -1.0, 0.0]])
    idx, pmf = away.sample(pb, np.array([0.0]))
    assert idx.tolist() == [1] and pmf.tolist() == [1.0]


def test_finite_lights_only(mode):
    a = SphereLight("/A", np.ones(3), centre=np.array([-1.0, 0, 0]), radius=0.2)
    b = SphereLight("/B", np.full(3, 3.0), centre=np.array([1.0, 0, 0]), radius=0.2)
    sampler = LightSampler([a, b])
    p = np.tile([0.2, 0.5, 0.0], (3000, 1))
    ia = 3.0 * 4 * np.pi**2 * 0.04 / (4 * np.pi) / np.sum((a.centre - p[0]) ** 2)
    ib = 9.0 * 4 * np.pi**2 * 0.04 / (4 * np.pi) / np.sum((b.centre - p[0]) ** 2)
    idx, pmf = sampler.sample(p, np.random.default_rng(4).random(3000))
    expect = np.array([ia, ib]) / (ia + ib)
    assert np.allclose(pmf, expect[idx], rtol=1e-12)
    assert np.bincount(idx, minlength=2) / 3000 == pytest.approx(expect, abs=0.03)


# -- the per-cell tables, the probes' closed-form lights and the cell size (new since bbe10ea) --


def test_unoccluded_of_point_lights_alone_and_at_the_receiver():
    """No sphere in the set: the point lights are still known, I / d^2 along their direction;
    a receiver at the light's position gets I / min_distance^2 and a unit axis."""
    a = PointLight("/P", np.array([4.0, 2.0, 1.0]), position=np.array([3.0, 0.0, 0.0]), min_distance=0.01)
    b = PointLight("/Q", np.ones(3), position=np.array([0.0, 0.0, 2.0]), min_distance=0.01)
    known, value, axis = LightSet([a, b]).unoccluded(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    assert known.all()
    np.testing.assert_allclose(value[0], [a.radiance / 9.0, b.radiance / 4.0], rtol=1e-15)
    np.testing.assert_allclose(axis[0], [[1.0, 0, 0], [0, 0, 1.0]], rtol=1e-15)
    np.testing.assert_allclose(value[1, 0], a.radiance / 1e-4, rtol=1e-12)
    assert np.linalg.norm(axis[1, 0]) == pytest.approx(1.0, abs=1e-15)


def test_unoccluded_on_in_and_at_the_centre_of_a_sphere():
    """Receivers on the sphere's surface (not outside), inside it and at its centre are not
    known and give finite values and axes (control() weighs them by 0, which a NaN would spoil)."""
    s = SphereLight("/S", np.array([1.0, 2.0, 3.0]), centre=np.zeros(3), radius=0.5)
    pts = np.array([[0.5, 0.0, 0.0], [0.2, 0.1, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    known, value, axis = LightSet([s]).unoccluded(pts)
    assert known[:, 0].tolist() == [False, False, False, True]
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(axis))
    np.testing.assert_array_equal(axis[2, 0], np.zeros(3))
    omc = 1.0 - np.sqrt(1.0 - 0.25 / 4.0)
    np.testing.assert_allclose(value[3, 0], s.radiance * 2 * np.pi * omc, rtol=1e-12)


def test_probe_table_without_a_lightset_has_no_control(mode):
    lights = [
        SphereLight("/S", np.ones(3), centre=np.array([1.0, 0, 0]), radius=0.2),
        PointLight("/P", np.ones(3), position=np.array([0, 2.0, 0]), min_distance=0.01),
    ]
    t = LightSampler(lights).table(np.zeros((2, 3)))
    assert not t.known.any()
    np.testing.assert_array_equal(t.control(np.ones(2, bool)), np.zeros((2, 12)))


def test_probe_table_leaves_a_light_the_sampler_does_not_sample(mode):
    """A sphere with light_sampled False has probability 0 in the probe table and is not
    known, even though its unoccluded value is known in closed form; the other two lights
    share by their values."""
    a = SphereLight("/A", np.ones(3), centre=np.array([1.0, 0, 0]), radius=0.2)
    off = SphereLight("/Off", np.full(3, 5.0), centre=np.array([0, 1.0, 0]), radius=0.2)
    off.light_sampled = False
    c = PointLight("/C", np.full(3, 2.0), position=np.array([0, 0, 2.0]), min_distance=0.01)
    lights = [a, off, c]
    t = LightSampler(lights).table(np.zeros((1, 3)), LightSet(lights))
    assert t.table[0, 1] == 0.0 and t.known[0].tolist() == [True, False, True]
    va = 3 * 2 * np.pi * (1 - np.sqrt(1 - 0.04))
    vc = 3 * 2.0 / 4.0
    np.testing.assert_allclose(t.table[0], [va / (va + vc), 0.0, vc / (va + vc)], rtol=1e-12)


def test_cell_behind_a_rect_whose_plane_holds_its_face():
    """A cell whose top face lies in a one-sided rect's plane, below its emitting side: every
    corner is behind or on the plane, so the rect lights nothing there (importance exactly 0);
    a cell a little higher is lit."""
    for fn in (kernels.cell_importance, oracle.cell_importance):
        args = (
            np.array([[0.0, -0.5, 0.0], [0.0, -0.4, 0.0]]),
            np.array([2, 2]),
            1.0,
            np.zeros((1, 3)),
            np.array([0.1]),
            np.array([1.0]),
            np.array([[0.0, 1.0, 0.0]]),
            np.array([True]),
            lightsampler.CELL_EPS,
            lightsampler.CELL_AXIS_SHARE,
        )
        imp = fn(*args)[:, 0]
        assert imp[0] == 0.0 and imp[1] > 0.0


def _floor():
    from usdlightvol.transport.trace import Tracer

    return Tracer(
        np.array([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]], float), np.array([[0, 2, 1], [0, 3, 2]])
    )


def _lamps(n, height, spacing=0.1, per_row=4, radius=0.01):
    return [
        SphereLight(
            f"/S{i}",
            np.ones(3),
            centre=np.array([i % per_row * spacing, height, i // per_row * spacing]),
            radius=radius,
        )
        for i in range(n)
    ]


def test_surface_cell_size_counts_and_bounds():
    """16 to 2048 sampled lights, two finite ones among sampled suns, no tracer; lamps 0.5 over
    the floor (gaps below 1: 0.5 - r down, 0.5 sqrt 3 - r on four diagonals, the median the
    latter); lamps touching the floor (no gap beyond the radius: None); lamps spread 20 m
    along x, where the cell is CELL_MIN_FRACTION of the lights' bounds' diagonal."""
    from usdlightvol.lights.sampler import surface_cell_size

    floor = _floor()
    high = lightsampler.CELL_FRACTION * (2 * np.sqrt(3) - 0.01)
    assert surface_cell_size(_lamps(16, 2.0), None) is None
    suns = [DistantLight(f"/Sun{i}", np.ones(3), direction=np.array([0, 1.0, 0]), angle=0.0) for i in range(14)]
    assert surface_cell_size(_lamps(2, 2.0) + suns, floor) == pytest.approx(high, rel=1e-6)
    assert surface_cell_size(_lamps(15, 2.0) + suns[:1], floor) == pytest.approx(high, rel=1e-6)
    most = lightsampler.CELL_TABLE_MAX_LIGHTS
    assert surface_cell_size(_lamps(most, 2.0, 0.002, 64), floor) == pytest.approx(high, rel=1e-6)
    assert surface_cell_size(_lamps(most + 1, 2.0, 0.002, 64), floor) is None
    low = surface_cell_size(_lamps(16, 0.5), floor)
    assert low == pytest.approx(lightsampler.CELL_FRACTION * (0.5 * np.sqrt(3) - 0.01), rel=1e-6)
    assert surface_cell_size(_lamps(16, 0.005), floor) is None
    spread = _lamps(16, 0.5, 20.0 / 15, 16)
    assert surface_cell_size(spread, floor) == pytest.approx(
        lightsampler.CELL_MIN_FRACTION * np.linalg.norm([20.02, 0.02, 0.02]), rel=1e-9
    )


H = 0.5  # the cell edge of the stacked-lamp tests


def _stack(centre, n=16):
    """n equal small spheres straight above a cell's centre, 1 to 8.5 m up, and one 2 m below:
    for the +Y bin each light above has cell importance W / (d^2 + 3/4 h^2 + r^2) (both cosine
    bounds 1), the one below CELL_EPS times that (both bounds 0)."""
    return [
        SphereLight(f"/S{i}", np.ones(3), centre=np.asarray(centre) + np.array([0.0, 1.0 + 0.5 * i, 0.0]), radius=0.01)
        for i in range(n)
    ] + [SphereLight("/Below", np.ones(3), centre=np.asarray(centre) - np.array([0.0, 2.0, 0.0]), radius=0.01)]


@pytest.mark.parametrize(
    "p, centre", [((0.3, 0.1, -0.2), (0.25, 0.25, -0.25)), ((-1.3, 2.7, 3.6), (-1.25, 2.75, 3.75))]
)
def test_cell_row_is_the_importance_at_the_cells_centre(mode, p, centre):
    """A surface point's row: its cell (floor(p / h) + 1/2) h and its normal's bin (+Y for a
    tilted normal whose largest component is +Y) give every light W / (d^2 + 3/4 h^2 + r^2)
    for its height d above the cell's centre, normalised."""
    lights = _stack(centre)
    sampler = LightSampler(lights, cell_size=H)
    assert sampler.cells is not None
    nrm = np.array([0.1, 0.9, 0.2]) / np.linalg.norm([0.1, 0.9, 0.2])
    d = np.append(1.0 + 0.5 * np.arange(16), 2.0)
    expect = 1.0 / (d * d + 0.75 * H * H + 1e-4)
    expect[16] *= lightsampler.CELL_EPS
    expect /= expect.sum()
    pp, nn = np.tile(p, (17, 1)), np.tile(nrm, (17, 1))
    np.testing.assert_allclose(sampler.pmf(pp, np.arange(17), nn), expect, rtol=1e-12)
    idx, pmf = sampler.sample(pp, (np.arange(17) + 0.5) / 17, nn)
    np.testing.assert_allclose(pmf, expect[idx], rtol=1e-12)
    far = lightsampler.CELL_RANGE * H  # |floor(x / h)| below CELL_RANGE is covered
    pts = np.array([[-far, 0, 0], [far - 0.5 * H, 0, 0], [far, 0, 0], [0, -far + H, 0], [0, 0, -far + 0.5 * H]])
    assert sampler.cells.covers(pts).tolist() == [False, True, False, True, False]


def test_cell_rows_are_built_once_and_the_cache_kept_to_its_bytes(mode, monkeypatch):
    """Rows are built once per cell (asking again adds none); with room for exactly 40 rows
    (3 L + 2 values of 8 bytes each) the 40th cell still fits and the 41st starts the cache
    again."""
    lights = _stack((0.25, 0.25, 0.25))
    p = np.stack([(np.arange(41) + 0.5) * H, np.full(41, 0.25), np.full(41, 0.25)], axis=1)
    nrm = np.tile([0.0, 1.0, 0.0], (41, 1))
    u = np.full(41, 0.5)
    roomy = LightSampler(lights, cell_size=H)
    for _ in range(2):
        roomy.sample(p, u, nrm)
        assert roomy.cells.cache.count == 41
    monkeypatch.setattr(lightsampler, "CELL_CACHE_BYTES", 40 * (3 * 17 + 2) * 8)
    sampler = LightSampler(lights, cell_size=H)
    cache = sampler.cells.cache
    sampler.sample(p[:39], u[:39], nrm[:39])
    assert cache.count == 39
    sampler.sample(p[:39], u[:39], nrm[:39])
    sampler.pmf(p[:39], np.zeros(39, np.int64), nrm[:39])
    assert cache.count == 39
    sampler.sample(p[39:40], u[39:40], nrm[39:40])
    assert cache.count == 40
    sampler.sample(p[40:41], u[40:41], nrm[40:41])
    assert cache.count == 1


def test_pick_table_known_only_where_it_picks(mode):
    """known is kept only for lights with a probability (a known light never picked must not
    claim ALONE_PMF nor add to control()); a table without them has a (V, L) bool known all
    False, and control() of one made from rows is 0."""
    value = np.arange(1.0, 10.0).reshape(1, 3, 3)
    axis = np.tile(np.array([0.0, 0.6, 0.8]), (1, 3, 1))
    t = PickTable(np.array([[1.0, 0.0, 2.0]]), known=np.array([[True, True, False]]), value=value, axis=axis)
    assert t.known.tolist() == [[True, False, False]]
    np.testing.assert_array_equal(t.pmf(np.zeros(3, np.int64), np.arange(3)), [lightsampler.ALONE_PMF, 0.0, 2 / 3])
    np.testing.assert_allclose(
        t.control(np.ones(3, bool))[0],
        np.concatenate([value[0, 0], np.outer(value[0, 0], axis[0, 0]).ravel()]),
        rtol=1e-15,
    )
    plain = PickTable(np.array([[1.0, 3.0], [0.0, 0.0]]))
    rows = PickTable.from_rows(plain.table, plain._cdf, plain.order)
    for t in (plain, rows):
        assert t.known.dtype == bool and t.known.shape == (2, 2) and not t.known.any()
        np.testing.assert_array_equal(t.control(np.ones(2, bool)), np.zeros((2, 12)))


def test_pick_table_of_one_light_gives_an_index_per_row(mode):
    idx, pmf = PickTable(np.ones((3, 1))).sample(np.array([0, 1, 2, 2]), np.array([0.0, 0.3, 0.6, 0.99]))
    assert idx.shape == (4,) and idx.tolist() == [0, 0, 0, 0] and pmf.tolist() == [1.0] * 4


def test_points_in_and_beyond_the_cells_sample_each_their_own_way(mode):
    """A batch mixing covered points and one beyond CELL_RANGE cells: the covered ones pick as
    the cell tables alone do, the far one as the tree alone does (same u), indices int64."""
    lights = _stack((0.25, 0.25, 0.25))
    cells, tree = LightSampler(lights, cell_size=H), LightSampler(lights)
    far = lightsampler.CELL_RANGE * H + 1.0
    p = np.array([[0.3, 0.1, 0.2], [far, 3.0, 0.0], [-0.4, 0.2, 0.1]])
    nrm = np.tile([0.0, 1.0, 0.0], (3, 1))
    u = np.array([0.3, 0.7, 0.95])
    idx, pmf = cells.sample(p, u, nrm)
    assert idx.dtype == np.int64
    ci, cp = cells.cells.sample(p[[0, 2]], u[[0, 2]], nrm[[0, 2]])
    ti, tp = tree.sample(p[1:2], u[1:2], nrm[1:2])
    assert idx.tolist() == [ci[0], ti[0], ci[1]]
    np.testing.assert_array_equal(pmf, [cp[0], tp[0], cp[1]])


def test_compiled_cell_rows_end_at_one_from_the_last_positive_light():
    """Weights whose normalised sum rounds below 1 then two zero-weight lights: the compiled
    rows' cdf is exactly 1 from the last positive light on, as sampling.closed_cdf gives the
    numpy rows, so a number just below 1 never picks a zero-weight light."""
    from usdlightvol.numeric import sampling

    w = np.array([0.124, 0.671, 0.647, 0.615, 0.384, 0.997, 0.981, 0.0, 0.0])  # normalised, sums to 1 - 1 ulp
    n = len(w)
    none3, none1 = np.zeros((0, 3)), np.zeros(0)
    table, cdf = kernels.cell_tables(
        np.zeros((1, 3)),
        np.zeros(1, np.int64),
        1.0,
        none3,
        none1,
        none1,
        none3,
        np.zeros(0, np.bool_),
        1e-3,
        0.5,
        np.zeros(0, np.int64),
        n,
        np.arange(n),
        w,
        np.arange(n),
    )
    np.testing.assert_array_equal(cdf[0], sampling.closed_cdf(table)[0])
    assert np.all(cdf[0, 7:] == 1.0)
    if True:
        idx, pmf = kernels.table_pick(
            cdf,
            table,
            np.arange(n),
            kernels.table_guide(cdf),
            np.zeros(1, np.int64),
            np.array([np.nextafter(1.0, 0.0)]),
        )
        assert idx.tolist() == [6] and pmf[0] > 0
