"""The light sampler: the BVH's and the cell tables' picks against their own pmf() (chi-square),
pmf sums to 1 and is never 0 for a light that reaches the point, the probes' tables (weights
from the closed-form unoccluded light, the control sums), the batched LightSet against each
light, and 1024 lamps against the analytic sum."""

import numpy as np
import pytest
from pxr import UsdLux

from tests.support import numpy_oracle as oracle
from tests.support.numpy_oracle import cell_importance
from tests.support.scenes import new_stage, place, probe_sh
from tests.support.stats import chi_square
from usdlightvol.lights import sampler as lightsampler
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sampler import LightSampler, LightSet, surface_cell_size
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric import kernels, sampling
from usdlightvol.transport.trace import Tracer


def _lights(n=40, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        c = rng.uniform(-3, 3, 3)
        L = rng.uniform(0.5, 5.0, 3)
        kind = i % 4
        if kind == 0:
            out.append(SphereLight(f"/S{i}", L, centre=c, radius=rng.uniform(0.01, 0.3)))
        elif kind == 1:
            out.append(PointLight(f"/P{i}", L, position=c, min_distance=1e-3))
        elif kind == 2:
            out.append(
                AreaLight(f"/R{i}", L, centre=c, ex=np.array([0.3, 0, 0]), ey=np.array([0, 0, 0.2]), shape="rect")
            )  # emits along -(ex x ey) = +Y
        else:
            out.append(
                AreaLight(f"/D{i}", L, centre=c, ex=np.array([0.2, 0, 0]), ey=np.array([0, 0.2, 0]), shape="disk")
            )
    out.append(DistantLight("/Sun", np.ones(3), direction=np.array([0, 1.0, 0]), angle=0.0))
    out.append(DomeLight("/Dome", np.ones(3), texture=rng.random((8, 16, 3))))
    return out


POINTS = np.array([[0.0, 0.0, 0.0], [2.5, -1.0, 1.0], [-2.0, 2.9, -2.5]])
NORMALS = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-0.6, -0.8, 0.0]])


@pytest.mark.parametrize("with_normal", [False, True])
def test_bvh_picks_chi_square_against_pmf(with_normal):
    lights = _lights()
    sampler = LightSampler(lights)
    n = 100_000
    for p, nrm in zip(POINTS, NORMALS):
        pp = np.tile(p, (n, 1))
        nn = np.tile(nrm, (n, 1)) if with_normal else None
        idx, pmf = sampler.sample(pp, np.random.default_rng(1).random(n), nn)
        every = sampler.pmf(pp[: len(lights)], np.arange(len(lights)), None if nn is None else nn[: len(lights)])
        # a tree node whose lights all face away loses its share: no light is picked then
        none = pmf == 0
        assert every.sum() <= 1.0 + 1e-12
        assert none.mean() == pytest.approx(1.0 - every.sum(), abs=0.005)
        assert np.allclose(pmf[~none], every[idx[~none]], rtol=1e-12)  # sample reports what pmf() says
        counts = np.bincount(idx[~none], minlength=len(lights))
        expected = every * n
        keep = expected > 5
        assert counts[~keep].sum() <= max(5, 3 * expected[~keep].sum())
        assert chi_square(counts, expected, min_expected=5, low="drop") > 1e-3


def test_pmf_is_zero_only_where_the_light_cannot_reach():
    lights = _lights()
    sampler = LightSampler(lights)
    for p, nrm in zip(POINTS, NORMALS):
        pmf = sampler.pmf(np.tile(p, (len(lights), 1)), np.arange(len(lights)), np.tile(nrm, (len(lights), 1)))
        for light, q in zip(lights, pmf):
            c, r = light.bounds()
            if light.infinite:
                assert q > 0
                continue
            behind = light.kind == "area" and (p - c) @ light.normal <= 0
            below = (c - p) @ nrm < -r  # wholly below the receiver's horizon
            if not (behind or below):
                assert q > 0, light.path
            if behind:
                assert q == 0.0


def test_probe_tables_chi_square_and_bvh_order():
    lights = _lights()
    sampler = LightSampler(lights)
    table = sampler.table(POINTS)
    n = 100_000
    for row in range(len(POINTS)):
        rows = np.full(n, row)
        idx, pmf = table.sample(rows, np.random.default_rng(row).random(n))
        assert np.allclose(pmf, table.table[row, idx])
        assert table.table[row].sum() == pytest.approx(1.0)
        expected = table.table[row] * n
        counts = np.bincount(idx, minlength=len(lights))
        assert chi_square(counts, expected, min_expected=5, low="drop") > 1e-3
    assert sorted(sampler.order.tolist()) == list(range(len(lights)))


def test_lightset_batches_agree_with_each_light():
    lights = [light for light in _lights() if light.kind != "dome"]
    ls = LightSet(lights)
    n = 4000
    rng = np.random.default_rng(5)
    idx = rng.integers(0, len(lights), n)
    p = rng.uniform(-1, 1, (n, 3))
    u = rng.random((n, 2))
    s = ls.sample(idx, p, u)
    for i, light in enumerate(lights):
        sel = idx == i
        ref = light.sample(p[sel], u[sel])
        assert np.allclose(s.wi[sel], ref.wi) and np.allclose(s.value[sel], ref.value)
        assert np.allclose(s.pdf[sel], ref.pdf)
        assert np.allclose(ls.pdf(idx[sel], p[sel], s.wi[sel]), light.pdf(p[sel], s.wi[sel]))
        t, r = ls.hit(idx[sel], p[sel], s.wi[sel])
        tr, rr = light.hit(p[sel], s.wi[sel])
        assert np.array_equal(np.isfinite(t), np.isfinite(tr)) and np.allclose(r, rr)


def _sphere_sh(p, centre, radius, L):
    v = centre - p
    d = np.linalg.norm(v)
    s2 = (radius / d) ** 2
    return L * (1 - np.sqrt(1 - s2)) / 2, L * s2 / 2 * v / d


@pytest.mark.parametrize("n_side", [1, 32])
def test_lamps_against_the_analytic_sum(n_side):
    """1024 small lamps (or one of the same total power) over probes, no geometry: L0 and L1
    against the sum of each sphere's exact SH (1%)."""
    st = new_stage()
    L = 500.0 * 1024 / n_side**2
    xs = (np.arange(n_side) + 0.5) / n_side * 8 - 4 if n_side > 1 else np.zeros(1)
    centres = []
    for i, x in enumerate(xs):
        for j, z in enumerate(xs):
            lamp = place(UsdLux.SphereLight.Define(st, f"/L{i}_{j}"), translate=(x, 2.5, z))
            lamp.CreateRadiusAttr(0.02)
            lamp.CreateIntensityAttr(L)
            centres.append((x, 2.5, z))
    pts = np.array([[0.0, 1.0, 0.0], [2.0, 0.2, -1.5], [-3.5, 2.0, 3.0]])
    L0, L1, _ = probe_sh(st, pts, samples=2048)
    for p, l0, l1 in zip(pts, L0, L1):
        r0 = np.zeros(1)
        r1 = np.zeros(3)
        for c in centres:
            a, b = _sphere_sh(p, np.array(c), 0.02, L)
            r0 += a
            r1 += b
        assert l0[0] == pytest.approx(r0[0], rel=0.01)
        assert np.allclose(l1[0], r1, rtol=0.02, atol=0.01 * r0[0])


def test_unoccluded_values_are_the_closed_forms():
    """LightSet.unoccluded: a sphere's value / 4pi and value x axis / 2pi are its exact L0 and
    L1; a point light's I / d^2 along its direction; other lights and receivers inside a
    sphere are not known."""
    lights = [light for light in _lights() if light.kind != "dome"]
    ls = LightSet(lights)
    pts = POINTS + 0.01
    known, value, axis = ls.unoccluded(pts)
    for j, light in enumerate(lights):
        for i, p in enumerate(pts):
            if type(light) is SphereLight and np.linalg.norm(light.centre - p) > light.radius:
                l0, l1 = _sphere_sh(p, light.centre, light.radius, light.radiance)
                assert known[i, j]
                np.testing.assert_allclose(value[i, j] / (4 * np.pi), l0, rtol=1e-12)
                _, dir1 = _sphere_sh(p, light.centre, light.radius, 1.0)
                np.testing.assert_allclose(
                    value[i, j][:, None] * axis[i, j][None, :] / (2 * np.pi), np.outer(light.radiance, dir1), rtol=1e-12
                )
            elif type(light) is PointLight:
                d = light.position - p
                assert known[i, j]
                np.testing.assert_allclose(value[i, j], light.radiance / (d @ d), rtol=1e-12)
                np.testing.assert_allclose(axis[i, j], d / np.linalg.norm(d), rtol=1e-12)
            else:
                assert not known[i, j]
    inside = ls.unoccluded(np.array([lights[0].centre]))[0]
    assert not inside[0, 0]


def test_probe_table_weights_known_lights_by_their_value_and_hides_them_from_mis():
    """With the LightSet, a known light's pick probability is its unoccluded value's share
    (independently: the summed closed forms), pmf() says ALONE_PMF for it (MIS weight 0 for
    rays that find it there, 1 where its own pdf is 0), and control() sums value and value x
    axis over the allowed ones."""
    lights = [
        SphereLight(
            f"/S{i}",
            np.array([1.0, 2.0, 3.0]) * (i + 1),
            centre=np.array([i - 1.0, 2.0, 0.5 * i]),
            radius=0.1 + 0.05 * i,
        )
        for i in range(3)
    ]
    lights.append(
        AreaLight(
            "/R",
            np.ones(3),
            centre=np.array([0.0, 3.0, 0.0]),
            ex=np.array([0, 0, 0.2]),
            ey=np.array([0.3, 0, 0]),
            shape="rect",
        )
    )  # emits along -Y, toward p
    sampler = LightSampler(lights)
    ls = LightSet(lights)
    p = np.array([[0.2, 0.0, -0.1], [1.0, 1.0, 1.0]])
    t = sampler.table(p, ls)
    l0 = np.array([[_sphere_sh(q, s.centre, s.radius, s.radiance)[0].sum() * 4 * np.pi for s in lights[:3]] for q in p])
    rest = 1.0 - t.table[:, 3]
    np.testing.assert_allclose(t.table[:, :3], rest[:, None] * l0 / l0.sum(axis=1, keepdims=True), rtol=1e-12)
    assert np.all(t.table[:, 3] > 0)
    alone = t.pmf(np.array([0, 1, 1]), np.array([0, 1, 2]))
    assert np.all(alone == lightsampler.ALONE_PMF)
    assert np.all(sampling.power_heuristic(np.full(3, 1 / (4 * np.pi)), 4 * alone * 1e-6) == 0.0)
    assert np.all(sampling.power_heuristic(np.full(3, 1 / (4 * np.pi)), 4 * alone * 0.0) == 1.0)
    assert np.allclose(t.pmf(np.array([0, 1]), np.array([3, 3])), t.table[:, 3])
    allowed = np.array([True, False, True, True])
    c = t.control(allowed)
    for row, q in enumerate(p):
        r0 = sum(_sphere_sh(q, lights[j].centre, lights[j].radius, lights[j].radiance)[0] for j in (0, 2))
        r1 = sum(
            np.outer(lights[j].radiance, _sphere_sh(q, lights[j].centre, lights[j].radius, 1.0)[1]) for j in (0, 2)
        )
        np.testing.assert_allclose(c[row, :3] / (4 * np.pi), r0, rtol=1e-12)
        np.testing.assert_allclose(c[row, 3:].reshape(3, 3) / (2 * np.pi), r1, rtol=1e-12)


# -- per-cell tables at surface points ---------------------------------------------------------


@pytest.mark.parametrize("compiled", [True, False])
def test_cell_table_picks_chi_square_against_pmf(compiled):
    """Surface points with a cell size: picks against pmf() (chi-square), pmfs summing to 1
    over the lights, the pick's own pmf reported, and 0 only for a one-sided planar emitter the
    point is behind."""
    if True:
        lights = _lights()
        sampler = LightSampler(lights, cell_size=0.5)
        assert sampler.cells is not None
        n = 100_000
        for p, nrm in zip(POINTS, NORMALS):
            pp, nn = np.tile(p, (n, 1)), np.tile(nrm, (n, 1))
            idx, pmf = sampler.sample(pp, np.random.default_rng(2).random(n), nn)
            every = sampler.pmf(pp[: len(lights)], np.arange(len(lights)), nn[: len(lights)])
            assert every.sum() == pytest.approx(1.0, abs=1e-12)
            np.testing.assert_allclose(pmf, every[idx], rtol=1e-12)
            counts = np.bincount(idx, minlength=len(lights))
            expected = every * n
            keep = expected > 5
            assert counts[~keep].sum() <= max(5, 3 * expected[~keep].sum())
            assert chi_square(counts, expected, min_expected=5, low="drop") > 1e-3
            for light, q in zip(lights, every):
                if q == 0:
                    assert light.kind == "area" and (p - light.centre) @ light.normal <= 0, light.path


def test_cell_importance_by_hand():
    """One cell (edge h, centre 0, normals bin +Y) and sphere lights of weight W, radius r:
    straight above, W / (d^2 + 3/4 h^2 + r^2); level with the cell, that times share x the
    cosine of 90 degrees less delta (the light's and the cell's half-angle) plus (1 - share) x
    the cosine of 90 degrees less the bin's half-angle (acos 1/sqrt 3) and delta; far below,
    that times CELL_EPS."""
    h, r, w, d = 0.2, 0.05, 3.0, 4.0
    half = np.sqrt(3) / 2 * h
    base = w / (d * d + half * half + r * r)
    lc = np.array([[0, d, 0], [d, 0, 0], [0, -d, 0]], float)
    for compiled in (True, False):
        fn = kernels.cell_importance if compiled else cell_importance
        args = (
            np.zeros((1, 3)),
            np.array([2]),
            h,
            lc,
            np.full(3, r),
            np.full(3, w),
            np.zeros((3, 3)),
            np.zeros(3, bool),
            lightsampler.CELL_EPS,
            lightsampler.CELL_AXIS_SHARE,
        )
        imp = fn(*args)[0]
        delta = np.arcsin((r + half) / d)
        share = lightsampler.CELL_AXIS_SHARE
        level = share * np.cos(np.pi / 2 - delta) + (1 - share) * np.cos(np.pi / 2 - np.arccos(1 / np.sqrt(3)) - delta)
        np.testing.assert_allclose(imp, base * np.array([1.0, level, lightsampler.CELL_EPS]), rtol=1e-12)


def test_cell_tables_leave_far_points_to_the_tree():
    lights = _lights()
    sampler = LightSampler(lights, cell_size=0.5)
    tree = LightSampler(lights)
    far = np.array([[0.5 * lightsampler.CELL_RANGE + 1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    nrm = np.array([[0, 1.0, 0], [0, 1.0, 0]])
    assert sampler.cells.covers(far).tolist() == [False, True]
    ids = np.array([0, 0])
    got = sampler.pmf(far, ids, nrm)
    assert got[0] == tree.pmf(far[:1], ids[:1], nrm[:1])[0]
    assert got[1] == sampler.cells.pmf(far[1:], ids[1:], nrm[1:])[0]


def test_surface_cell_size_from_the_lights_surroundings():
    """16 lamps 2 m over a wide floor: from each, 5 of the 14 directions find the floor (down at
    2 - r, four diagonals at 2 sqrt 3 - r): the median gap is 2 sqrt 3 - r."""
    lamps = [
        SphereLight(f"/S{i}", np.ones(3), centre=np.array([i % 4 * 0.1, 2.0, i // 4 * 0.1]), radius=0.01)
        for i in range(16)
    ]
    floor = Tracer(
        np.array([[-50, 0, -50], [50, 0, -50], [50, 0, 50], [-50, 0, 50]], float), np.array([[0, 2, 1], [0, 3, 2]])
    )
    assert surface_cell_size(lamps, floor) == pytest.approx(lightsampler.CELL_FRACTION * (2 * np.sqrt(3) - 0.01))
    assert surface_cell_size(lamps[: lightsampler.CELL_TABLE_MIN_LIGHTS - 1], floor) is None
    assert surface_cell_size(lamps, Tracer(np.zeros((0, 3)), np.zeros((0, 3), np.int64))) is None


def test_guided_table_pick_equals_the_plain_search():
    """kernels.table_pick starts from its guide: the same picks as the numpy search over the
    whole cdf, for rows with zero-probability lights and numbers on the guide's bucket edges."""
    from usdlightvol.lights.sampler import PickTable

    rng = np.random.default_rng(7)
    imp = rng.random((5, 37)) * (rng.random((5, 37)) > 0.4)
    imp[2, :] = 0.0
    imp[2, 5] = 1.0
    t = PickTable(imp, rng.permutation(37))
    rows = np.repeat(np.arange(5), 400)
    u = np.concatenate([rng.random(5 * 300), np.tile(np.arange(100) / 100.0, 5)])
    u[-37:] = np.arange(37) / 37
    rows = rows[: len(u)]
    out = [t.sample(rows, u), oracle.table_pick(t._cdf, t.table, t.order, rows, u)]
    np.testing.assert_array_equal(out[0][0], out[1][0])
    np.testing.assert_array_equal(out[0][1], out[1][1])
    assert np.all(out[0][1] > 0)


def test_cell_rows_kept_or_rebuilt_give_the_same_picks(monkeypatch):
    """Rows kept from earlier calls, rows rebuilt after the cache starts again (a tiny
    CELL_CACHE_BYTES) and a fresh sampler's rows pick alike; threads share the rows."""
    from concurrent.futures import ThreadPoolExecutor

    lights = _lights()
    rng = np.random.default_rng(8)
    p = rng.uniform(-4, 4, (5000, 3))
    nrm = rng.normal(size=(5000, 3))
    u = rng.random(5000)
    ref = LightSampler(lights, cell_size=0.6).sample(p, u, nrm)
    warm = LightSampler(lights, cell_size=0.6)
    warm.sample(p[::-1], u, nrm[::-1])
    with ThreadPoolExecutor(2) as pool:
        parts = list(
            pool.map(lambda s: warm.sample(p[s : s + 500], u[s : s + 500], nrm[s : s + 500]), range(0, 5000, 500))
        )
    np.testing.assert_array_equal(np.concatenate([a for a, _ in parts]), ref[0])
    np.testing.assert_array_equal(np.concatenate([b for _, b in parts]), ref[1])
    monkeypatch.setattr(lightsampler, "CELL_CACHE_BYTES", 50 * 8 * (3 * len(lights) + 2))  # 50 rows
    small = LightSampler(lights, cell_size=0.6)
    got = [small.sample(p[s : s + 40], u[s : s + 40], nrm[s : s + 40]) for s in range(0, 5000, 40)]
    np.testing.assert_array_equal(np.concatenate([a for a, _ in got]), ref[0])
    np.testing.assert_array_equal(np.concatenate([b for _, b in got]), ref[1])
    assert small.cells.cache.count <= 50
