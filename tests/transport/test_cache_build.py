"""Exact checks of cache.py written for its mutation run (docs/mutation.md): the key grid, the
numpy fallbacks, the landing-ray budget, the gather rays per cell and per solve, the solve, the
scene-level entry points.  Most drive RadianceCache.build with its tracing steps (_landings,
_gather) replaced by stubs that return chosen hits, so every count and value has an answer worked
out by hand; the rest compare the real tracing helpers with independent numpy code."""

from types import SimpleNamespace

import numpy as np
import pytest

from tests.support import numpy_oracle as oracle
from tests.support.scenes import cube, material, new_stage, volume
from tests.support.stats import mean_within_sigmas
from usdlightvol.numeric import kernels
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport import radiance_cache as cache
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer

B = cache.KEY_BITS
UP = np.array([0.0, 1.0, 0.0])
_NO_CELLS = (np.zeros(0, np.int64), np.zeros((0, 3)))  # _gather's cells when none is known


def _packed(q, b):
    """Keys by hand: 19 bits per quantised axis, 3 bits of the signed dominant axis, then 2
    bits of part 0."""
    q = np.asarray(q, np.int64)
    return ((((q[:, 0] << B) | q[:, 1]) << B | q[:, 2]) << 3 | np.asarray(b, np.int64)) << 2


# -- the key grid --------------------------------------------------------------------------------------
def test_empty_cache_grid_doubles_the_edge_only_past_its_limit():
    lim = (1 << B) - 4  # cells per axis the grid may span
    lo = np.array([10.0, -3.0, 0.5])
    c = cache.RadianceCache.empty(1.0, lo, lo + [lim - 1, 2.0, 0.0], 3)
    assert c.cell_size == 1.0
    assert c.base.dtype == np.int64 and c.base.tolist() == [9, -4, -1]  # floor(lo / h) - 1
    assert c.cell_size == cache.RadianceCache.empty(1.0, lo, lo + [0.0, lim - 1, 0.0], 3).cell_size
    c2 = cache.RadianceCache.empty(1.0, lo, lo + [lim, 2.0, 0.0], 3)
    assert c2.cell_size == 2.0 and c2.base.tolist() == [4, -3, -1]
    assert cache.RadianceCache.empty(0.5, lo, lo + [0.0, 0.0, 2.0 * lim - 1], 3).cell_size == 2.0
    assert cache.RadianceCache.empty(0.25, -lo, -lo + [1.0, 1.0, 1.0], 3).base.tolist() == [-41, 11, -3]
    assert c.keys.dtype == np.int64 and c.keys.shape == (0,)
    assert c.indirect.shape == c.direct.shape == (3, 0, 3) and c.indirect is not c.direct
    assert isinstance(c.stats, cache.CacheStats) and c.stats.cells == 0
    mine = cache.CacheStats(cells=7)
    assert cache.RadianceCache.empty(1.0, lo, lo + 1, 2, mine).stats is mine
    # the corners of the box are inside the grid after the doubling
    far = cache.RadianceCache.empty(1.0, lo, lo + [3.0 * lim, 1.0, 1.0], 1)
    corners = np.array([lo, lo + [3.0 * lim, 1.0, 1.0]])
    assert np.all(far.keys_of(corners, np.array([UP, UP])) >= 0)


def test_keys_of_packs_the_cell_and_the_signed_axis_by_hand():
    c = cache.RadianceCache.empty(0.5, np.zeros(3), np.full(3, 4.0), 1)
    assert c.base.tolist() == [-1, -1, -1]
    p = np.array([[0.0, 0.0, 0.0], [0.74, 1.26, 3.99], [0.25, 0.75, 1.75], [3.0, 0.1, 0.2], [-0.4, 2.0, 0.0]])
    n = np.array([[1.0, 0, 0], [-0.9, 0.1, 0.3], [0, 1.0, 0], [0.1, -0.8, 0.5], [0.1, 0.2, -0.9]])
    q = np.array([[1, 1, 1], [2, 3, 8], [1, 2, 4], [7, 1, 1], [0, 5, 1]])  # floor(p / 0.5) + 1
    assert c.keys_of(p, n).tolist() == _packed(q, [0, 1, 2, 3, 5]).tolist()
    assert c.keys_of(np.array([[-0.6, 0.0, 0.0]]), np.array([UP])).tolist() == [-1]  # below the base


def _random_cache(rng, k=4):
    c = cache.RadianceCache.empty(0.7, np.zeros(3), np.full(3, 30.0), k)
    p = rng.random((3000, 3)) * 40.0 - 5.0
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    keys = c.keys_of(p, n)
    c.keys = np.unique(keys[keys >= 0])
    c.indirect = rng.random((k, len(c.keys), 3))
    return c, p, n


def test_lookup_values_and_add_to():
    rng = np.random.default_rng(3)
    c, p, n = _random_cache(rng)
    want = np.searchsorted(c.keys, c.keys_of(p, n))
    want = np.where((want < len(c.keys)) & (c.keys[np.minimum(want, len(c.keys) - 1)] == c.keys_of(p, n)), want, -1)
    got = c.index_of(c.keys_of(p, n))
    assert np.array_equal(got, want) and np.any(got < 0) and np.any(got >= 0)
    cell = got[got >= 0]
    rep = rng.integers(0, 50, len(cell))
    v = c.values(cell, rep)
    assert v.shape == (len(cell), 3)
    assert np.array_equal(v, np.stack([c.indirect[r % 4, i] for r, i in zip(rep, cell)]))
    # add_to: path p of replicate (p // per) % reps looks up solve (that % K)
    m = 500
    pid = rng.permutation(2 * m)[:m]
    beta, alb = rng.random((m, 3)), rng.random((m, 3))
    cells = np.where(rng.random(m) < 0.3, -1, rng.integers(0, len(c.keys), m))
    cells[:8] = [0, 0, 1, -1, 0, len(c.keys) - 1, 2, 0]  # the first cell and the last one too
    c0 = np.full((2 * m, 3), 0.25)
    c.add_to(c0, pid, beta, alb, cells, 7, 6)
    ref = np.full((2 * m, 3), 0.25)
    for i in range(m):
        if cells[i] >= 0:
            ref[pid[i]] += beta[i] * alb[i] * c.indirect[((pid[i] // 7) % 6) % 4, cells[i]]
    assert np.allclose(c0, ref, rtol=1e-12, atol=0)


def test_lookup_of_a_cache_without_cells_misses():
    c = cache.RadianceCache.empty(0.5, np.zeros(3), np.ones(3), 2)
    assert c.lookup(np.array([[0.2, 0.3, 0.4]]), np.array([UP]), None).tolist() == [-1]  # nothing to trace


def test_hash_table_is_the_smallest_power_of_two_over_twice_the_cells():
    c = cache.RadianceCache.empty(0.5, np.zeros(3), np.ones(3), 1)
    for n, size in ((0, 16), (7, 16), (8, 32), (15, 32), (16, 64), (100, 256), (128, 512)):
        c.keys, c.slots = np.arange(n, dtype=np.int64) * 8, None
        slots = c.index()
        assert len(slots) == size, n
        assert c.index() is slots  # made once
        assert sorted(slots[slots >= 0].tolist()) == list(range(n))


def test_count_tallies_found_and_missed():
    c = cache.RadianceCache.empty(0.5, np.zeros(3), np.ones(3), 1)
    c.count(3, 1)
    c.count(np.int64(2), 5)
    assert c.stats.lookups == [5, 6] and all(type(x) is int for x in c.stats.lookups)


def test_find_of_the_first_and_last_keys_and_a_key_past_the_end():
    keys = np.array([5, 9, 12], np.int64)
    assert cache.find(keys, np.array([5, 12, 13, 4, -1], np.int64)).tolist() == [0, 2, -1, -1, -1]
    assert cache.find(np.array([-1], np.int64), np.array([-1], np.int64)).tolist() == [-1]
    assert cache.find(keys, np.array([9], np.int64)).dtype == np.int64
    assert cache.find(np.array([0, 3], np.int64), np.array([3, 0, -1], np.int64)).tolist() == [
        1,
        0,
        -1,
    ]  # key 0 is a key


def test_chunks_cover_the_range_in_order_on_any_thread_count(monkeypatch):
    monkeypatch.setattr(cache, "CHUNK", 4)
    for threads in (None, 1, 2, 3):
        got = cache._chunks(10, threads, lambda i, s: (i, s.start, s.stop))
        assert got == [(0, 0, 4), (1, 4, 8), (2, 8, 10)]
    assert cache._chunks(0, 2, lambda i, s: i) == []
    assert cache._chunks(4, 2, lambda i, s: (i, s.start, s.stop)) == [(0, 0, 4)]


# -- build with stub tracing -------------------------------------------------------------------------
class _Recorder:
    """Stubs of _landings and _gather: landings returns `land`; gather returns, per generation,
    for each gather ray the direct value direct(p) and a hit chosen by hit(p, gen)."""

    def __init__(self, land, direct=None, hit=None):
        self.land, self.direct, self.hit = land, direct, hit
        self.calls, self.gathers = [], []

    def landings(self, integ, o, d, threads, seed):
        self.calls.append((o.copy(), d.copy()))
        if self.land is None:
            z = np.zeros((0, 3))
            return z, z, np.zeros(0, np.int64), np.zeros(0, np.int64)
        return self.land(o, d)

    def gather(self, integ, c, p, n, prims, cells, threads, seed, gen):
        known = cells[0]
        self.gathers.append(
            SimpleNamespace(p=p.copy(), n=n.copy(), prims=prims.copy(), known=known.copy(), cell=c.cell_size, gen=gen)
        )
        m = len(p)
        direct = self.direct(p) if self.direct else np.zeros((m, 3))
        ray, key, alb, z, zray, znew = [], [], [], [], [], []
        if self.hit is not None:
            for r in range(m):
                h = self.hit(p[r], gen)
                if h is None:
                    continue
                q, a, new = h
                ray.append(r)
                key.append(c.keys_of(q[None], UP[None])[0])
                alb.append(a)
                if new:
                    znew.append(len(ray) - 1)
                    key[-1] = -1  # its cell is made in the next generation
                    z.append(q)
                    zray.append(r)
        e = np.zeros((0, 3))
        z = np.array(z).reshape(-1, 3) if z else e
        return cache._Gathered(
            direct,
            np.array(ray, np.int64),
            np.array(key, np.int64),
            np.array(alb, np.float32).reshape(-1, 3),
            z,
            np.array(zray, np.int64),
            np.tile(UP, (len(z), 1)),
            np.full(len(z), 2, np.int64),
            np.array(znew, np.int64),
        )


def _stub_integ(replicates=2, vertices=((-10.0, -10.0, -10.0), (300.0, 300.0, 300.0)), empty=False):
    return SimpleNamespace(
        scene=SimpleNamespace(vertices=np.array(vertices, np.float64).reshape(-1, 3)),
        tracer=SimpleNamespace(rays=0, empty=empty, occluded=lambda o, d, t: np.zeros(len(o), bool)),
        replicates=replicates,
    )


def _install(monkeypatch, rec):
    monkeypatch.setattr(cache, "_landings", rec.landings)
    monkeypatch.setattr(cache, "_gather", rec.gather)


@pytest.mark.parametrize(
    "voxels, per, kept",
    [
        (8, 4096, 8),  # MIN_LANDING_RAYS spread over few voxels
        (1000, 33, 1000),  # ceil(32768 / 1000)
        (2000, 32, 2000),  # LANDING_RAYS
        (5000, 26, 5000),  # MAX_LANDING_RAYS // 5000
        (4096, 32, 4096),  # exactly MAX_LANDING_RAYS: nothing dropped
        (40000, 4, 32768),  # MIN_PER_VOXEL, voxels subsampled to MAX_LANDING_RAYS / 4
    ],
)
def test_landing_ray_budget(monkeypatch, voxels, per, kept):
    rec = _Recorder(None)
    land = _landing_at({0: A, 1: Bc})
    rec.land = lambda o, d: land(o, d)
    _install(monkeypatch, rec)
    pts = np.random.default_rng(1).random((voxels, 3)) * 50.0
    half = voxels // 2
    c = cache.RadianceCache.build(_stub_integ(), [pts[:half], pts[half:]], 0.5, seed=2)
    assert c.stats.landing_rays == per * kept and c.stats.cells == 2 and c.stats.generations == 1
    ((o, d),) = rec.calls
    assert o.shape == (per * kept, 3)
    vox = o[::per]
    assert np.array_equal(o, np.repeat(vox, per, axis=0))  # each voxel's rays together
    # the voxels kept are distinct voxels of the input, in input order
    idx = np.nonzero((pts[:, None, :] == vox[None, :100, :]).all(-1).T)[1] if kept < voxels else None
    if kept == voxels:
        assert np.array_equal(vox, pts)
    else:
        assert len(np.unique(vox, axis=0)) == kept
        assert np.all(np.diff(idx) > 0) and len(idx) == 100
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert mean_within_sigmas(d, 4.0, axis=0)  # uniform on the sphere
    assert mean_within_sigmas(d[:, 2] ** 2 - 1 / 3, 4.0)


def test_build_without_points_or_geometry_is_empty(monkeypatch):
    rec = _Recorder(None)
    _install(monkeypatch, rec)
    integ = _stub_integ(replicates=3)
    for c in (
        cache.RadianceCache.build(integ, [], 0.5),
        cache.RadianceCache.build(integ, [np.zeros((0, 3))], 0.5),
        cache.RadianceCache.build(_stub_integ(replicates=3, empty=True), [np.ones((5, 3))], 0.5),
    ):
        assert c.stats.landing_rays == 0 and c.stats.cells == 0 and len(c.keys) == 0
        assert c.indirect.shape == (3, 0, 3) and c.cell_size == 0.5
        assert c.base.tolist() == [-21, -21, -21]  # floor(-10 / 0.5) - 1
    assert rec.calls == []
    # no vertices: the grid spans the unit box from 0 (a cell edge of 2e-6 fits 2^19 cells of it)
    c = cache.RadianceCache.build(_stub_integ(vertices=np.zeros((0, 3)), empty=True), [np.ones((5, 3))], 2e-6)
    assert c.cell_size == 2e-6 and c.base.tolist() == [-1, -1, -1]


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_build_refuses_a_bad_cell_size(bad):
    with pytest.raises(ValueError, match="cache cell size must be positive and finite"):
        cache.RadianceCache.build(_stub_integ(), [np.ones((2, 3))], bad)


def test_replicates_default_to_the_integrators_and_at_least_one(monkeypatch):
    _install(monkeypatch, _Recorder(None))
    assert cache.RadianceCache.build(_stub_integ(5), [np.ones((2, 3))], 0.5).indirect.shape[0] == 5
    assert cache.RadianceCache.build(_stub_integ(5), [np.ones((2, 3))], 0.5, replicates=3).indirect.shape[0] == 3
    assert cache.RadianceCache.build(_stub_integ(5), [np.ones((2, 3))], 0.5, replicates=0).indirect.shape[0] == 1


def _landing_at(points_by_ray):
    """A _landings stub: ray i (of the rays traced) lands at points_by_ray[i] (normal +y)."""

    def land(o, d):
        rays = np.array(sorted(points_by_ray), np.int64)
        lp = np.array([points_by_ray[r] for r in rays], np.float64)
        return lp, np.tile(UP, (len(rays), 1)), np.full(len(rays), 1, np.int64), rays

    return land


def test_cell_edge_is_a_tenth_of_the_median_landing_distance(monkeypatch):
    # one voxel at the origin: 32768 rays; five land, at distances 3, 4, 5, 10, 50 along their rays
    dist = {0: 3.0, 7: 4.0, 8: 5.0, 20: 10.0, 33: 50.0}
    rec = _Recorder(None)

    def land(o, d):
        rays = np.array(sorted(dist), np.int64)
        lp = o[rays] + d[rays] * np.array([dist[r] for r in rays])[:, None]
        return lp, np.tile(UP, (5, 1)), np.ones(5, np.int64), rays

    rec.land = land
    _install(monkeypatch, rec)
    integ = _stub_integ(vertices=((-60.0, -60.0, -60.0), (60.0, 60.0, 60.0)))
    c = cache.RadianceCache.build(integ, [np.zeros((1, 3))], 2.0)
    assert c.cell_size == pytest.approx(0.5, rel=1e-12)  # 0.1 x 5
    assert c.base.tolist() == [-121, -121, -121]  # floor(-60 / 0.5) - 1
    assert rec.gathers[0].cell == c.cell_size
    assert cache.RadianceCache.build(integ, [np.zeros((1, 3))], 0.4).cell_size == 0.4  # smaller already
    assert cache.RadianceCache.build(integ, [np.zeros((1, 3))], 0.5).cell_size == 0.5


# cells of edge 0.5 (the voxel is far away: the landing distances keep the edge), normal +y
A, Bc, C, D, E = (
    np.array(x) for x in ([0.6, 0.6, 0.6], [2.1, 0.6, 0.6], [0.6, 2.1, 0.6], [0.6, 0.6, 2.1], [4.1, 4.1, 4.1])
)
JIT = np.array([0.1, 0.1, 0.1])  # a second point in the same cell


def _cell_build(monkeypatch, landings, replicates=2, gathers=1.0, direct=None, hit=None, seed=0):
    rec = _Recorder(_landing_at(landings), direct, hit)
    _install(monkeypatch, rec)
    c = cache.RadianceCache.build(_stub_integ(replicates), [np.full((1, 3), 250.0)], 0.5, seed=seed, gathers=gathers)
    return c, rec


def _cell_of(c, p):
    return c.keys_of(p, np.tile(UP, (len(p), 1)))


def test_gather_rays_per_cell_and_per_solve(monkeypatch):
    # cell A: 1 landing point (solve 0); cell B: 3 (rays 0, 1, 2: solves 0, 1, 0); C: 5; one point
    # far outside the key grid (no cell)
    land = {
        4: A,
        0: Bc,
        1: Bc + JIT,
        2: Bc + 2 * JIT,
        10: C,
        11: C + JIT,
        12: C,
        13: C + JIT,
        14: C + 2 * JIT,
        30: np.array([1e9, 0.0, 0.0]),
    }
    for gathers, rays in ((1.0, (16, 24, 40)), (2.5, (20, 60, 100)), (0.1, (16, 16, 16))):
        c, rec = _cell_build(monkeypatch, land, gathers=gathers)
        (g,) = rec.gathers
        assert c.cell_size == 0.5 and c.stats.cells == 3 and c.stats.generations == 1
        cells = _cell_of(c, g.p)
        assert np.all(np.diff(cells) >= 0)  # rays grouped by cell, in key order
        ka, kb, kc = _cell_of(c, np.array([A, Bc, C]))
        assert [np.sum(cells == k) for k in (ka, kb, kc)] == list(rays)
        assert c.stats.gather_rays == sum(rays) == len(g.p)
        assert np.array_equal(g.known, np.sort([ka, kb, kc]))
        assert np.array_equal(g.n, np.tile(UP, (len(g.p), 1))) and np.all(g.prims == 1)
        # ray j of a cell belongs to solve j % 2 and starts at one of that solve's landing points
        # (cell A has none for solve 1: its rays start from the cell's only point)
        for k, pts in (
            (ka, {0: [A], 1: [A]}),
            (kb, {0: [Bc, Bc + 2 * JIT], 1: [Bc + JIT]}),
            (kc, {0: [C, C, C + 2 * JIT], 1: [C + JIT, C + JIT]}),
        ):
            mine = g.p[cells == k]
            for r in (0, 1):
                allowed = np.array(pts[r])
                assert np.all((mine[r::2, None, :] == allowed[None]).all(-1).any(-1))
        # every allowed point is picked (uniformly: the 3 of cell C's solve 0 about equally)
        if gathers == 2.5:
            mine = g.p[cells == kc][0::2]
            picks = [(mine == q).all(-1).sum() for q in (C + 2 * JIT,)] + [(mine == C).all(-1).sum()]
            assert picks[0] + picks[1] == 50 and 10 <= picks[0] <= 24  # 1/3 of 50 each of 3 points


def test_gather_picks_are_uniform_over_the_landing_points(monkeypatch):
    pts = {i: A + JIT * (i / 4) for i in range(4)}  # one cell, solves 0, 1, 0, 1
    c, rec = _cell_build(monkeypatch, pts, gathers=250.0)  # 8000 rays: 4000 per solve, 2 points each
    p = rec.gathers[0].p
    assert len(p) == 8000
    for r, own in ((0, (0, 2)), (1, (1, 3))):
        got = p[r::2]
        share = (got[:, None, :] == np.array([pts[i] for i in own])[None]).all(-1).mean(axis=0)
        assert share.sum() == 1.0 and np.all(np.abs(share - 0.5) < 0.03), share


def test_gather_cap_scales_the_rays_per_cell_down(monkeypatch):
    land = {4: A, 0: Bc, 1: Bc + JIT, 2: Bc + 2 * JIT, 10: C, 11: C + JIT, 12: C, 13: C + JIT, 14: C + 2 * JIT}
    for cap, gathers, rays in (
        (50, 1.0, (10, 15, 25)),
        (50, 2.0, (11, 33, 55)),
        (5, 1.0, (2, 2, 2)),
        (80, 1.0, (16, 24, 40)),
    ):
        monkeypatch.setattr(cache, "MAX_GATHER_RAYS", cap)
        c, rec = _cell_build(monkeypatch, land, gathers=gathers)
        cells = _cell_of(c, rec.gathers[0].p)
        ka, kb, kc = _cell_of(c, np.array([A, Bc, C]))
        assert [np.sum(cells == k) for k in (ka, kb, kc)] == list(rays), cap


def test_more_solves_than_min_rays_get_a_ray_each(monkeypatch):
    c, rec = _cell_build(monkeypatch, {0: A}, replicates=20, direct=lambda p: np.full((len(p), 3), 3.0))
    assert len(rec.gathers[0].p) == 20 and c.indirect.shape == (20, 1, 3)
    assert np.array_equal(c.direct, np.full((20, 1, 3), 3.0))  # each solve's one ray


def test_grid_of_a_large_scene_spans_every_axis(monkeypatch):
    _install(monkeypatch, _Recorder(None))
    integ = _stub_integ(vertices=((-1e6, 0.0, 0.0), (0.0, 0.0, 5e5)))
    c = cache.RadianceCache.build(integ, [np.ones((2, 3))], 1.0)
    assert c.cell_size == 2.0 and c.base.tolist() == [-500001, -1, -1]  # 1e6 cells along x: doubled once
    c = cache.RadianceCache.build(_stub_integ(vertices=((0.0, 0.0, 0.0), (1.0, 1e6, 1.0))), [np.ones((2, 3))], 1.0)
    assert c.cell_size == 2.0 and c.base.tolist() == [-1, -1, -1]


def test_solves_start_from_their_own_landing_points_in_every_cell(monkeypatch):
    """Three solves: cell A has a landing point of solve 1 only, cell B one of each solve and a
    second of solve 0 (rays 0-3); B's ray j starts at B's points of solve j % 3, A's rays of
    solves 0 and 2 at A's only point; D per solve is the mean over its own rays."""
    land = {1: A, 3: Bc, 4: Bc + JIT, 5: Bc + 2 * JIT, 6: Bc + 3 * JIT}  # solves (ray % 3): 1; 0, 1, 2, 0
    ident = {tuple(np.round(q, 9)): i for i, q in enumerate([A, Bc, Bc + JIT, Bc + 2 * JIT, Bc + 3 * JIT])}

    def direct(p):
        v = np.array([ident[tuple(np.round(q, 9))] for q in p], float)
        return np.stack([v, v, v], axis=1)

    c, rec = _cell_build(monkeypatch, land, replicates=3, direct=direct)
    p = rec.gathers[0].p
    cells = _cell_of(c, p)
    ka, kb = _cell_of(c, np.array([A, Bc]))
    assert ka < kb and np.sum(cells == ka) == 16 and np.sum(cells == kb) == 32
    v = direct(p)[:, 0]
    a, b = v[cells == ka], v[cells == kb]
    assert np.all(a == 0)
    assert set(b[0::3].tolist()) <= {1, 4} and set(b[1::3].tolist()) == {2} and set(b[2::3].tolist()) == {3}
    ia, ib = int(np.searchsorted(c.keys, ka)), int(np.searchsorted(c.keys, kb))
    assert np.array_equal(c.direct[:, ia, 0], [0, 0, 0])
    assert np.allclose(c.direct[:, ib, 0], [b[0::3].mean(), 2, 3], rtol=1e-12)


@pytest.mark.parametrize("albedo, direct, iterations", [(0.5, 4.0, 24), (0.5, 4e-9, 24), (0.9999, 1.0, 9999)])
def test_jacobi_stops_at_the_tolerance_or_the_iteration_cap(monkeypatch, albedo, direct, iterations):
    """One cell whose rays all come back to it: I_k = a D (1 - a^k) / (1 - a); the k-th change,
    D a^k, is first <= 1e-7 x max(D, I) at k = 24 for a = 1/2 (at any scale of D); a = 0.9999
    would need about 70000 steps, past the cap of 9999 (the albedo is float32)."""
    c, rec = _cell_build(
        monkeypatch, {0: A}, direct=lambda p: np.full((len(p), 3), direct), hit=lambda p, gen: (A, (albedo,) * 3, False)
    )
    assert c.stats.iterations == iterations
    k, a = iterations, float(np.float32(albedo))
    assert np.allclose(c.indirect, direct * a * (1 - a**k) / (1 - a), rtol=1e-9)


@pytest.mark.parametrize("scale", [1.0, 1e-9])
def test_solve_of_a_chain_and_a_cycle_of_cells(monkeypatch, scale):
    """Stub rays: every ray from A hits B (albedo a), from B hits C (albedo b), from C hits A half
    the time (in each solve), else misses; the direct value of a ray is that of its cell.  Per solve r:
    I_C = (a_C/2)(D_A + I_A), I_B = b (D_C + I_C), I_A = a (D_B + I_B), solved by hand."""
    dval = {0: 1.0, 1: 2.0, 2: 4.0}  # A, B, C by the key rank found below
    a, b, ac = 0.5, 0.8, 0.6

    def which(p):
        return int(np.argmin([np.abs(p - q).max() for q in (A, Bc, C)]))

    def direct(p):
        return scale * np.array([[dval[which(x)], 2 * dval[which(x)], 3.0] for x in p])

    seen = {"C": 0}

    def hit(p, gen):
        w = which(p)
        if w == 0:
            return Bc, (a, a, a), False
        if w == 1:
            return C, (b, b, b), False
        j = seen["C"]  # C's ray j: solve j % 2; rays 0, 1, 4, 5, ... hit
        seen["C"] += 1
        return (A, (ac, ac, ac), False) if (j // 2) % 2 == 0 else None

    land = {0: A, 1: A, 2: Bc, 3: Bc, 4: C, 5: C}
    c, rec = _cell_build(monkeypatch, land, direct=direct, hit=hit)
    assert c.stats.cells == 3 and c.stats.generations == 1
    ka, kb, kc = _cell_of(c, np.array([A, Bc, C]))
    ia, ib, ic = (int(np.searchsorted(c.keys, k)) for k in (ka, kb, kc))
    assert np.all(np.diff(c.keys) > 0) and sorted([ia, ib, ic]) == [0, 1, 2]
    assert c.stats.unresolved == 0.0  # misses are no unresolved hits
    for r in range(2):
        dA, dB, dC = (c.direct[r, i] for i in (ia, ib, ic))
        dA, dB, dC = dA / scale, dB / scale, dC / scale
        assert np.allclose(dA, [1, 2, 3]) and np.allclose(dB, [2, 4, 3]) and np.allclose(dC, [4, 8, 3])
        # I_A = a (D_B + b (D_C + (ac/2)(D_A + I_A)))
        k = a * b * ac / 2
        ia_ = (a * dB + a * b * dC + k * dA) / (1 - k)
        ic_ = ac / 2 * (dA + ia_)
        ib_ = b * (dC + ic_)
        assert np.allclose(c.indirect[r, ia] / scale, ia_, rtol=1e-6)
        assert np.allclose(c.indirect[r, ib] / scale, ib_, rtol=1e-6)
        assert np.allclose(c.indirect[r, ic] / scale, ic_, rtol=1e-6)
    # Jacobi stops once the change is below SOLVE_TOLERANCE of the largest value: the error
    # shrinks by a b ac / 2 = 0.12 every three steps, so a few tens of steps
    assert 5 < c.stats.iterations < 40


def test_each_solve_keeps_its_own_rays(monkeypatch):
    """Solve r's direct value is the mean over the cell's rays of solve r (rays j with j % K = r)."""
    land = {i: A + JIT * (i / 8) for i in range(6)}  # solves 0, 1, 2, 0, 1, 2

    def direct(p):
        v = np.round((p[:, 0] - A[0]) / JIT[0] * 8)  # the landing point's ray number
        return np.stack([v, v * v, np.ones(len(p))], axis=1)

    c, rec = _cell_build(monkeypatch, land, replicates=3, direct=direct, gathers=10.0)
    p = rec.gathers[0].p
    assert len(p) == 480
    for r in range(3):
        v = np.round((p[r::3, 0] - A[0]) / JIT[0] * 8)
        assert set(v.tolist()) <= {r, r + 3}
        assert np.allclose(c.direct[r, 0], [v.mean(), (v * v).mean(), 1.0], rtol=1e-12)
    assert np.array_equal(c.indirect, np.zeros_like(c.indirect))


def test_generations_follow_new_cells_and_stop_after_three(monkeypatch):
    """Rays from A find D (new), from D find E (new), from E find a fourth new cell F, which is
    beyond the last generation: E's hits are unresolved.  Each new landing point keeps the solve
    of the ray that found it."""
    F = np.array([4.1, 0.6, 4.1])
    nxt = {0: D, 1: E, 2: F}

    def hit(p, gen):
        return nxt[gen] + JIT * 0.5, (0.5, 0.5, 0.5), True

    c, rec = _cell_build(monkeypatch, {0: A, 1: A + JIT}, hit=hit, direct=lambda p: np.ones((len(p), 3)))
    assert c.stats.generations == 3 and c.stats.cells == 3 and len(rec.gathers) == 3
    assert [g.gen for g in rec.gathers] == [0, 1, 2]
    # generation 1: D's landing points are the 16 hits of A's rays, so 8 x 16 = 128 rays
    assert [len(g.p) for g in rec.gathers] == [16, 128, 1024]
    assert c.stats.gather_rays == 16 + 128 + 1024
    assert np.array_equal(rec.gathers[2].known, np.sort(_cell_of(c, np.array([A, D, E]))))
    assert c.stats.unresolved == pytest.approx(1024 / (16 + 128 + 1024))
    assert np.array_equal(np.sort(c.keys), np.sort(_cell_of(c, np.array([A, D, E]))))
    ie = int(np.searchsorted(c.keys, _cell_of(c, E[None])[0]))
    idd = int(np.searchsorted(c.keys, _cell_of(c, D[None])[0]))
    ia = int(np.searchsorted(c.keys, _cell_of(c, A[None])[0]))
    # D = 1 everywhere, albedo 1/2: I_E = 0 (its hits have no cell), I_D = (D_E + I_E) / 2,
    # I_A = (D_D + I_D) / 2
    assert np.allclose(c.direct, 1.0)
    assert np.array_equal(c.indirect[:, ie], np.zeros((2, 3)))
    assert np.allclose(c.indirect[:, idd], 0.5, rtol=1e-9) and np.allclose(c.indirect[:, ia], 0.75, rtol=1e-6)


def test_new_landing_points_keep_the_solve_of_their_ray(monkeypatch):
    """A's landing point 0 is solve 0's, point 1 solve 1's; A's ray j (solve j % 2) finds D at a
    point that remembers j; D's rays of solve r must start at points found by rays of solve r."""

    def hit(p, gen):
        if gen == 0:
            return D + JIT * 0.0, (0.5, 0.5, 0.5), True
        return None

    tag = {}

    def hit_tagged(p, gen):
        if gen == 0:
            j = len(tag)
            tag[j] = True
            return D + np.array([0.001 * j, 0.0, 0.0]), (0.5, 0.5, 0.5), True
        return None

    c, rec = _cell_build(monkeypatch, {0: A, 1: A + JIT}, hit=hit_tagged)
    g1 = rec.gathers[1].p
    j = np.round((g1[:, 0] - D[0]) / 0.001).astype(int)  # the gen-0 ray that found it
    assert len(g1) == 128
    for r in (0, 1):
        assert np.all(j[r::2] % 2 == r)


def test_build_reports_its_rays_and_times(monkeypatch):
    import time

    rec = _Recorder(_landing_at({0: A}))

    def gather(integ, c, p, *args):
        integ.tracer.rays += 1000
        return _Recorder.gather(rec, integ, c, p, *args)

    monkeypatch.setattr(cache, "_landings", rec.landings)
    monkeypatch.setattr(cache, "_gather", gather)
    integ = _stub_integ()
    integ.tracer.rays = 123
    t0, c0 = time.perf_counter(), time.process_time()
    c = cache.RadianceCache.build(integ, [np.full((1, 3), 250.0)], 0.5)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert c.stats.rays == 1000
    assert 0 < c.stats.seconds <= wall and 0 < c.stats.cpu_seconds <= cpu + 1e-3


# -- the real tracing helpers -------------------------------------------------------------------------
def _furnace_integ(albedo=0.5, samples=8):
    st = new_stage()
    cube(st, "/W/Box", size=2.0, inward=True, mat=material(st, "/W/M", (albedo,) * 3, (1.0,) * 3))
    scene = read_scene(st)
    return scene, ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles, scene.surface), samples, 1, threads=1)


def test_numpy_surface_hits_match_the_kernel():
    scene, integ = _furnace_integ()
    rng = np.random.default_rng(2)
    o = rng.uniform(-0.9, 0.9, (3000, 3)) - scene.origin
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o[:500] += 5.0 * d[:500]  # some origins outside the box: back faces or misses
    h = integ.tracer.closest(o, d)
    keep, org, ns, _ = oracle.surface_hits(o, d, h.prim, h.t, h.error, integ.normals, scene.double_sided)
    kk, korg, kns, _ = kernels.surface_hits(o, d, h.prim, h.t, h.error, integ.normals, scene.double_sided)
    assert 0 < len(keep) < 3000
    assert np.array_equal(keep, kk) and np.array_equal(ns, kns)
    np.testing.assert_allclose(org, korg, rtol=0, atol=1e-12)
    # normals face the ray, and the points are on the walls (|coordinate| = 1 on one axis, bake frame)
    assert np.all(np.einsum("ij,ij->i", ns, d[keep]) < 0)
    x = o[keep] + d[keep] * h.t[keep][:, None] + scene.origin
    assert np.allclose(np.abs(x).max(axis=1), 1.0, atol=1e-5)


def test_landings_are_the_first_front_hits_in_both_paths(monkeypatch):
    scene, integ = _furnace_integ()
    rng = np.random.default_rng(4)
    o = np.zeros((200, 3)) - scene.origin
    o[100:] += 3.0  # outside the box: only back faces (one-sided walls)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = [cache._landings(integ, o, d, 1, 0)]
    h = integ.tracer.closest(o, d)
    keep, org, ns, _ = oracle.surface_hits(o, d, h.prim, h.t, h.error, integ.normals, scene.double_sided)
    out.append((org, ns, scene.prim_of[h.prim[keep]], keep))
    (p, n, prim, ray), (p2, n2, prim2, ray2) = out
    assert np.array_equal(ray, ray2) and np.array_equal(n, n2) and np.array_equal(prim, prim2)
    np.testing.assert_allclose(p, p2, atol=1e-12)
    assert ray.tolist() == list(range(100))  # all from the centre, none from outside
    # from the centre of a 2-box, rays land at t = 1 / max |d| on the wall the ray faces
    t = 1.0 / np.abs(d[:100]).max(axis=1)
    x = p + scene.origin
    assert np.allclose(np.linalg.norm(x, axis=1), t * np.linalg.norm(d[:100], axis=1), atol=1e-4)
    assert np.all(prim == scene.prim_of[0]) and np.all(np.einsum("ij,ij->i", n, d[:100]) < 0)


def test_landings_do_not_depend_on_the_chunking(monkeypatch):
    scene, integ = _furnace_integ()
    rng = np.random.default_rng(8)
    o = rng.uniform(-0.8, 0.8, (1000, 3)) - scene.origin
    d = rng.normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    whole = cache._landings(integ, o, d, 1, 0)
    monkeypatch.setattr(cache, "CHUNK", 37)
    for threads in (1, 2):
        parts = cache._landings(integ, o, d, threads, 0)
        assert all(np.array_equal(a, b) for a, b in zip(whole, parts))
    assert whole[3].tolist() == list(range(1000))  # closed box: every ray lands
    e = np.zeros((0, 3))
    p, n, prim, ray = cache._landings(integ, e, e, 1, 0)
    assert p.shape == n.shape == (0, 3) and prim.shape == ray.shape == (0,)
    assert prim.dtype == ray.dtype == np.int64


def test_each_chunk_generation_and_seed_keys_its_own_numbers(monkeypatch):
    """The tracer's pass-through numbers (cut-outs) are keyed per landing chunk, per gather
    generation and chunk, and by the seed: no two batches of one build, and no batch of two
    seeds, share a key."""
    scene, integ = _furnace_integ()
    keys = []
    real = integ.tracer.salt
    monkeypatch.setattr(integ.tracer, "salt", lambda *k: keys.append(k) or real(*k), raising=False)
    monkeypatch.setattr(cache, "CHUNK", 8192)
    pts = _grid_pts(scene)
    got = {}
    for seed in (4, 5):
        keys.clear()
        c = cache.RadianceCache.build(integ, [pts], 0.3, seed=seed, threads=1)
        got[seed] = list(keys)
        assert len(set(keys)) == len(keys)
        assert c.stats.landing_rays == 32768 and len(keys) >= 4 + 3 * c.stats.generations
    assert not set(got[4]) & set(got[5])


def _grid_pts(scene):
    t = (np.arange(2) + 0.5) / 2 - 0.5
    return np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3) - scene.origin


def test_gather_rays_that_all_escape():
    """Points on a one-sided ground plane under no sky: every gather ray leaves the scene, so no
    hit, no new landing point, and D = 0."""
    from tests.support.scenes import quad

    st = new_stage()
    quad(st, "/W/Ground", (0, 0, 0), 5.0, 1, True, material(st, "/W/M", (0.5, 0.5, 0.5)))
    scene = read_scene(st)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles, scene.surface), 8, 1, threads=1)
    c = cache.RadianceCache.empty(0.25, scene.vertices.min(0), scene.vertices.max(0) + 1, 1)
    p = np.column_stack([np.linspace(-2, 2, 50), np.full(50, 1e-3), np.zeros(50)]) - scene.origin
    g = cache._gather(integ, c, p, np.tile(UP, (50, 1)), np.zeros(50, np.int64), _NO_CELLS, 1, 0, 0)
    assert np.array_equal(g.direct, np.zeros((50, 3)))
    assert g.ray.shape == g.key.shape == g.zray.shape == g.zprim.shape == (0,)
    assert g.ray.dtype == g.key.dtype == np.int64
    assert g.albedo.shape == (0, 3) and g.albedo.dtype == np.float32
    assert g.z.shape == g.nz.shape == (0, 3)


def test_furnace_gather_direct_and_hits_exact(monkeypatch):
    """In a closed box of emission 1 and albedo a, one gather ray per point: D = Le exactly for
    every ray where MIS combines the light sample and the ray's own emitter hit (each an unbiased
    estimate; their MIS sum, not exactly Le per ray, averages to it), every ray hits a wall of the
    box with albedo a, and hits in unknown cells are returned as new landing points."""
    scene, integ = _furnace_integ(0.5, samples=8)
    monkeypatch.setattr(cache, "CHUNK", 1000)  # four chunks: ray indices over all of them
    c = cache.RadianceCache.empty(0.25, scene.vertices.min(0), scene.vertices.max(0), 1)
    rng = np.random.default_rng(6)
    n_pts = 4000
    p = np.column_stack([rng.uniform(-0.9, 0.9, n_pts), np.full(n_pts, -1.0 + 1e-4), rng.uniform(-0.9, 0.9, n_pts)])
    p = p - scene.origin
    n = np.tile(UP, (n_pts, 1))
    prims = np.full(n_pts, scene.prim_of[0])
    g = cache._gather(integ, c, p, n, prims, _NO_CELLS, 1, 0, 0)
    assert g.direct.shape == (n_pts, 3)
    assert abs(g.direct.mean() - 1.0) < 0.02
    assert len(g.ray) == n_pts and np.array_equal(np.sort(g.ray), np.arange(n_pts))
    assert g.albedo.dtype == np.float32 and np.allclose(g.albedo, 0.5)
    # nothing known yet: every hit is a new landing point, its cell made by the next generation
    assert np.all(g.key == -1) and len(g.z) == n_pts and np.array_equal(g.znew, np.arange(n_pts))
    assert np.array_equal(g.zray, g.ray) and np.all(g.zprim == scene.prim_of[0])
    assert np.allclose(np.abs(g.z + scene.origin).max(axis=1), 1.0, atol=1e-3)
    # those cells made (the walls are flat: one part each), the same rays find them
    q = c.keys_of(g.z, g.nz)
    part, known, anchors = cache.split(integ.tracer, q, g.z, g.nz, c.lift)
    assert np.array_equal(part, q) and np.array_equal(known, np.unique(q))
    g2 = cache._gather(integ, c, p, n, prims, (known, anchors), 1, 0, 0)
    assert np.array_equal(g2.ray, g.ray) and np.array_equal(g2.key, q) and len(g2.z) == len(g2.znew) == 0
    # asked again (half the cells known), the same rays; hits in the other half are new
    g3 = cache._gather(integ, c, p, n, prims, (known[::2], anchors[::2]), 1, 0, 0)
    assert np.array_equal(g3.ray, g.ray)
    np.testing.assert_array_equal(g3.direct, g.direct)
    new = cache.find(known[::2], q) < 0
    assert np.array_equal(g3.key, np.where(new, -1, q)) and np.array_equal(g3.znew, np.nonzero(new)[0])
    assert np.array_equal(g3.zray, g3.ray[new]) and len(g3.z) == new.sum() > 0


def test_gather_with_no_points_and_with_no_surface():
    scene, integ = _furnace_integ()
    c = cache.RadianceCache.empty(0.25, scene.vertices.min(0), scene.vertices.max(0), 1)
    e = np.zeros((0, 3))
    g = cache._gather(integ, c, e, e, np.zeros(0, np.int64), _NO_CELLS, 1, 0, 0)
    assert g.direct.shape == (0, 3) and g.z.shape == (0, 3) and g.albedo.dtype == np.float32
    assert len(g.ray) == len(g.key) == len(g.zray) == len(g.zprim) == 0 and g.nz.shape == (0, 3)
    assert g.ray.dtype == g.key.dtype == g.zray.dtype == g.zprim.dtype == np.int64


# -- the scene-level entry points ---------------------------------------------------------------------
def test_initial_cell_size_is_a_sixteenth_of_the_extent():
    scene = SimpleNamespace(extent=lambda: 8.0)
    assert cache.initial_cell_size(scene) == 0.5


def test_gather_scale_at_and_past_its_ends():
    assert cache.gather_scale(-0.01) == 1.0 and cache.gather_scale(float("nan")) == 1.0
    assert cache.gather_scale(cache.GATHER_TARGET * 1.0001) == 1.0
    assert cache.gather_scale(cache.GATHER_TARGET / 3) == pytest.approx(9.0)
    assert cache.gather_scale(cache.GATHER_TARGET / 4) == 16.0 == cache.gather_scale(cache.GATHER_TARGET / 5)
    assert type(cache.gather_scale(0.005)) is float


def test_light_linking_applies_at_the_cache_points():
    """A sky linked only to the volume: the ground it would light gets none of it, by the light
    sample nor by the gather rays' own dome hits, so D = 0 in every cell (unlinked: D = Ls)."""
    from pxr import Sdf, UsdLux

    from tests.support.scenes import quad

    for linked in (True, False):
        st = new_stage()
        quad(st, "/W/Ground", (0, 0, 0), 2000.0, 1, True, material(st, "/W/M", (0.4, 0.4, 0.4)))
        sky = UsdLux.DomeLight.Define(st, "/W/Sky")
        sky.CreateIntensityAttr(0.8)
        if linked:
            coll = UsdLux.LightAPI(sky).GetLightLinkCollectionAPI()
            coll.CreateIncludeRootAttr(False)
            coll.CreateIncludesRel().AddTarget(Sdf.Path("/W/V"))
        volume(st, "/W/V")
        scene = read_scene(st)
        integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles, scene.surface), 64, 1, threads=1)
        c = cache.RadianceCache.build(integ, [np.array([[0.0, 1.0, 0.0]]) - scene.origin], 0.5, seed=1)
        assert c.stats.cells > 0
        if linked:
            assert np.array_equal(c.direct, np.zeros_like(c.direct))
        else:
            assert np.allclose(c.direct, 0.8, rtol=1e-6)


def test_numpy_surface_hits_of_one_double_sided_triangle():
    """One double-sided triangle (so a missed ray's placeholder triangle must be triangle 0) hit
    from both sides: the normal turns toward the ray, as in the kernel."""
    from tests.support.scenes import mesh

    st = new_stage()
    mesh(st, "/W/T", [(0, 0, 0), (1, 0, 0), (0, 0, 1)], [[0, 1, 2]], material(st, "/W/M"), double_sided=True)
    scene = read_scene(st)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles, scene.surface), 8, 1, threads=1)
    o = np.array([[0.2, 1.0, 0.2], [0.2, -1.0, 0.3], [5.0, 1.0, 5.0]]) - scene.origin
    d = np.array([[0, -1.0, 0], [0, 1.0, 0], [0, -1.0, 0]])
    h = integ.tracer.closest(o, d)
    keep, org, ns, _ = oracle.surface_hits(o, d, h.prim, h.t, h.error, integ.normals, scene.double_sided)
    kk, korg, kns, _ = kernels.surface_hits(o, d, h.prim, h.t, h.error, integ.normals, scene.double_sided)
    assert keep.tolist() == kk.tolist() == [0, 1]
    assert np.array_equal(ns, kns) and np.allclose(np.abs(ns[:, 1]), 1.0) and ns[0, 1] == -ns[1, 1]
    assert np.all(np.einsum("ij,ij->i", ns, d[:2]) < 0)
    np.testing.assert_allclose(org, korg, rtol=0, atol=1e-12)


def test_unresolved_fraction_of_a_single_gather_ray(monkeypatch):
    """gathers scales the cap too: at 1e-7 one solve's one cell gets a single ray, and its hit in
    a cell not in the cache makes the whole gather unresolved."""
    c, rec = _cell_build(monkeypatch, {0: A}, replicates=1, gathers=1e-7, hit=lambda p, gen: (E, (0.5,) * 3, False))
    assert len(rec.gathers[0].p) == 1 and c.stats.gather_rays == 1
    assert c.stats.unresolved == 1.0
