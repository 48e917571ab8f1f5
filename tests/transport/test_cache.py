"""The radiance cache (cache.py) against analytic answers, its hash grid, determinism, its hook in
the integrator (a miss takes the whole path) and, slow, its bias against Mitsuba 3."""

from pathlib import Path

import numpy as np
import pytest
from pxr import UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, place, quad, volume
from tests.support.stats import rms, se_of_mean, z_scores
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.transport import radiance_cache as cache
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer

ROOT = Path(__file__).resolve().parents[2]


def _integrator(stage, samples=64, seed=1, **techniques):
    scene = read_scene(stage)
    return scene, ProbeIntegrator(
        scene, Tracer(scene.vertices, scene.triangles, scene.surface), samples, seed, threads=1, **techniques
    )


def _grid(n, half):
    t = (np.arange(n) + 0.5) / n * 2 * half - half
    return np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)


def _furnace(albedo=0.5, emission=1.0):
    st = new_stage()
    cube(st, "/W/Box", size=2.0, inward=True, mat=material(st, "/W/M", (albedo,) * 3, (emission,) * 3))
    return st


# -- analytic answers ----------------------------------------------------------------------------
def test_furnace_cache_holds_every_bounce():
    """A closed box emitting Le with albedo a everywhere: radiance is Le / (1 - a) everywhere, so
    the cached indirect irradiance / pi is Le a / (1 - a) and the direct one Le, in every cell."""
    a, le = 0.5, 1.0
    scene, integ = _integrator(_furnace(a, le), samples=256)
    pts = _grid(4, 0.6) - scene.origin
    c = cache.RadianceCache.build(integ, [pts], 0.25, seed=3)
    assert c.stats.cells > 50 and c.stats.unresolved == 0.0
    assert c.stats.generations >= 1 and c.stats.iterations > 5
    # direct: the mean over cells is exact to the MIS estimate's noise; indirect: the solve mixes cells
    assert abs(c.direct.mean() - le) < 0.01 * le
    assert abs(c.indirect.mean() - le * a / (1 - a)) < 0.01 * le
    assert c.indirect.shape == (integ.replicates, c.stats.cells, 3)
    # per cell: the replicates' independent solves scatter about the answer by their own spread
    k = len(c.indirect)
    se = np.std(c.indirect[:, :, 0], axis=0, ddof=1) / np.sqrt(k)
    assert np.all(se > 0)
    assert 0.5 < rms(z_scores(c.indirect[:, :, 0].mean(axis=0), le * a / (1 - a), se)) < 1.6
    # probes with the cache: L0 = Le / (1 - a), L1 = 0
    integ = integ.with_cache(c)
    res = integ.run(pts, "/probe")
    assert abs(res.L0.mean() - le / (1 - a)) < 0.005 * le / (1 - a)
    assert np.allclose(res.L0, le / (1 - a), rtol=0.03)
    assert np.sqrt(np.mean((res.L1 / res.se_L1) ** 2)) < 1.6  # zero to within its errors
    found, missed = c.stats.lookups
    assert found > 0 and missed < 0.01 * found


def test_sky_over_ground_plane():
    """A constant sky of radiance Ls over a large one-sided ground plane of albedo a: the ground
    receives pi Ls from the sky and nothing else (I = 0, D = Ls exactly); a probe above it sees
    L0 = Ls (1 + a) / 2 and L1 = Ls (1 - a) / 2 along +y."""
    ls, a = 0.8, 0.4
    st = new_stage()
    quad(st, "/W/Ground", (0, 0, 0), 2000.0, 1, True, material(st, "/W/M", (a, a, a)))
    UsdLux.DomeLight.Define(st, "/W/Sky").CreateIntensityAttr(ls)
    scene, integ = _integrator(st, samples=4096)
    pts = np.array([[0.0, 1.0, 0.0], [0.5, 2.0, -0.3]]) - scene.origin
    c = cache.RadianceCache.build(integ, [pts], 0.5, seed=1)
    assert c.stats.cells > 0
    assert np.array_equal(c.indirect, np.zeros_like(c.indirect))
    assert np.allclose(c.direct, ls, rtol=1e-6)  # (the dome's colour is float32)
    integ = integ.with_cache(c)
    res = integ.run(pts, "/probe")
    assert np.allclose(res.L0, ls * (1 + a) / 2, rtol=0.01)
    assert np.allclose(res.L1[:, :, 1], ls * (1 - a) / 2, rtol=0.01)
    assert np.all(np.abs(res.L1[:, :, [0, 2]]) < 0.01 * ls)


# -- the hash grid ------------------------------------------------------------------------------------
def test_keys_quantise_position_and_dominant_normal_axis():
    rng = np.random.default_rng(5)
    p = rng.uniform(-3, 3, (2000, 3))
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = 0.37
    base = np.array([-20, -20, -20], np.int64)
    k = cache.cell_keys(p, n, 1 / h, base)
    # independent: integer cell and signed dominant axis, as tuples
    q = np.floor(p / h).astype(np.int64) - base
    ax = np.argmax(np.abs(n), axis=1)
    b = 2 * ax + (n[np.arange(len(n)), ax] < 0)
    ref = {tuple(r) for r in np.column_stack([q, b])}
    assert len(set(k.tolist())) == len(ref)  # one key per (cell, bin)
    for i, j in rng.integers(0, len(p), (500, 2)):
        same = np.array_equal(q[i], q[j]) and b[i] == b[j]
        assert (k[i] == k[j]) == same
    # the two faces of a corner in one cell, and the two sides of a card, get different keys
    corner = cache.cell_keys(
        np.array([[0.01, 0.01, 0.01]] * 4),
        np.array([[0, 1.0, 0], [1.0, 0, 0], [0, -1.0, 0], [-1.0, 0, 0]]),
        1 / h,
        base,
    )
    assert len(set(corner.tolist())) == 4
    # outside the 2^19-cell grid: -1
    far = cache.cell_keys(np.array([[-1e9, 0, 0], [1e9, 0, 0]]), np.array([[0, 1.0, 0]] * 2), 1 / h, base)
    assert np.all(far == -1)


def test_find_returns_the_index_or_minus_one():
    keys = np.array([3, 8, 40, 41, 1 << 50], np.int64)
    q = np.array([8, 3, 1 << 50, 7, 42, -1, 0, 1 << 60], np.int64)
    assert cache.find(keys, q).tolist() == [1, 0, 4, -1, -1, -1, -1, -1]
    assert cache.find(np.zeros(0, np.int64), q).tolist() == [-1] * len(q)


def test_lookup_finds_the_cells_of_the_landing_points():
    scene, integ = _integrator(_furnace())
    pts = _grid(3, 0.5) - scene.origin
    c = cache.RadianceCache.build(integ, [pts], 0.3, seed=2)
    assert np.all(np.diff(c.keys) > 0)  # sorted, unique
    # a point just inside the floor (y = -1 + eps, normal +y) is in the floor's cell there
    p = np.array([[0.05, -0.999, 0.05]]) - scene.origin
    i = c.lookup(p, np.array([[0.0, 1.0, 0.0]]), integ.tracer)[0]
    assert i >= 0 and c.keys[i] == c.keys_of(p, np.array([[0.0, 1.0, 0.0]]))[0]  # one part: part 0
    # the same place with a normal no wall has there, and a point far away: not cached
    assert c.lookup(p, np.array([[0.0, -1.0, 0.0]]), integ.tracer)[0] == -1
    assert c.lookup(np.array([[50.0, 50.0, 50.0]]), np.array([[0.0, 1.0, 0.0]]), integ.tracer)[0] == -1


# -- determinism -------------------------------------------------------------------------------------
def test_build_is_deterministic_for_a_seed_and_any_thread_count():
    scene, integ = _integrator(_furnace(0.6))
    pts = _grid(3, 0.5) - scene.origin
    a = cache.RadianceCache.build(integ, [pts], 0.3, seed=4, threads=1)
    b = cache.RadianceCache.build(integ, [pts], 0.3, seed=4, threads=2)
    c = cache.RadianceCache.build(integ, [pts], 0.3, seed=5, threads=1)
    assert np.array_equal(a.keys, b.keys) and np.array_equal(a.indirect, b.indirect)
    assert np.array_equal(a.direct, b.direct)
    assert not np.array_equal(a.indirect, c.indirect)


# -- the integrator's hook -----------------------------------------------------------------------
def test_lookups_that_miss_take_the_whole_path_bit_for_bit():
    """An empty cache: every lookup misses, and the bake equals one without a cache."""
    scene, integ = _integrator(_furnace(0.7), samples=32)
    pts = _grid(2, 0.5) - scene.origin
    off = integ.run(pts, "/probe")
    empty = cache.RadianceCache(
        0.3, np.zeros(3, np.int64), np.zeros(0, np.int64), np.zeros((8, 0, 3)), np.zeros((8, 0, 3)), cache.CacheStats()
    )
    integ = integ.with_cache(empty)
    on = integ.run(pts, "/probe")
    assert np.array_equal(off.L0, on.L0) and np.array_equal(off.L1, on.L1)
    assert empty.stats.lookups[0] == 0 and empty.stats.lookups[1] > 0


def test_cache_switch_and_max_depth_turn_it_off():
    scene, integ = _integrator(_furnace(0.7), samples=32)
    pts = _grid(2, 0.5) - scene.origin
    off = integ.run(pts, "/probe")
    integ = integ.with_cache(cache.RadianceCache.build(integ, [pts], 0.3, seed=1))
    again = integ.with_cache(None).run(pts, "/probe")  # the cache option off: whole paths
    assert np.array_equal(off.L0, again.L0)
    assert integ.cache.stats.lookups == [0, 0]
    on = integ.run(pts, "/probe")
    assert not np.array_equal(off.L0, on.L0) and integ.cache.stats.lookups[0] > 0


def test_cache_agrees_with_whole_paths_and_is_less_noisy():
    """A room with a block and a sphere light: probes with and without the cache agree within
    their errors, and the cache's estimated error is the smaller."""
    st = new_stage()
    cube(st, "/W/Room", size=4.0, inward=True, mat=material(st, "/W/M", (0.7, 0.7, 0.7)))
    cube(st, "/W/Block", centre=(0.8, -1.5, 0.3), size=1.0, mat=material(st, "/W/R", (0.8, 0.3, 0.2)))
    lamp = UsdLux.SphereLight.Define(st, "/W/Lamp")
    lamp.CreateRadiusAttr(0.2)
    lamp.CreateIntensityAttr(20.0)
    scene, integ = _integrator(st, samples=256)
    pts = _grid(4, 1.4) - scene.origin
    off = integ.run(pts, "/probe")
    integ = integ.with_cache(cache.RadianceCache.build(integ, [pts], 0.2, seed=1))
    on = integ.run(pts, "/probe")
    ok = (off.backface < 0.1) & (on.backface < 0.1)  # probes inside the block are not baked
    off.L0, off.se_L0, on.L0, on.se_L0 = off.L0[ok], off.se_L0[ok], on.L0[ok], on.se_L0[ok]
    m = off.L0.mean()
    # means over all probes: within 3 combined standard errors plus 1 % for the cache's bias
    se = se_of_mean(np.sqrt(off.se_L0**2 + on.se_L0**2))
    assert abs(on.L0.mean() - m) < 3 * se + 0.01 * m
    assert rms(z_scores(on.L0, off.L0, on.se_L0, off.se_L0)) < 1.5
    assert np.sqrt(np.mean(on.se_L0**2)) < 0.7 * np.sqrt(np.mean(off.se_L0**2))


def test_bake_option_and_result(tmp_path):
    st = _furnace(0.5)
    volume(st, "/W/Vol", size=(1.5, 1.5, 1.5), resolution=(3, 3, 3))
    path = tmp_path / "f.usda"
    st.GetRootLayer().Export(str(path))
    on = usdlightvol.bake(str(path), output=str(tmp_path / "on.usda"), samples=512)
    off = usdlightvol.bake(str(path), output=str(tmp_path / "off.usda"), samples=512, cache=False)
    assert off.cache is None and on.cache.cells > 0 and on.cache.lookups[0] > 0
    for r in (on, off):
        g = vdb.read(r.volumes[0].vdb_file)
        assert abs(g["L0"].mean() - 2.0) < 0.01 * 2.0  # Le / (1 - a)
        assert np.allclose(g["L0"], 2.0, rtol=0.06)
    with pytest.raises(usdlightvol.BakeError, match="cache"):
        usdlightvol.bake(str(path), output=str(tmp_path / "x.usda"), samples=8, cache="yes")


def test_cli_no_cache_flag(tmp_path, capsys):
    import json

    from usdlightvol import cli

    st = _furnace(0.5)
    volume(st, "/W/Vol", size=(1.5, 1.5, 1.5), resolution=(3, 3, 3))  # big enough for a cache (caches.py)
    path = tmp_path / "f.usda"
    st.GetRootLayer().Export(str(path))
    out = {}
    for flag in ([], ["--no-cache"]):
        assert (
            cli.main(
                ["bake", str(path), "-o", str(tmp_path / f"o{len(flag)}.usda"), "--samples", "16", "--json", "-q"]
                + flag
            )
            == 0
        )
        out[bool(flag)] = json.loads(capsys.readouterr().out)
    assert out[False]["cache"]["cells"] > 0 and out[False]["cache"]["lookups"][0] > 0
    assert out[True]["cache"] is None


# -- bias against Mitsuba (slow) -------------------------------------------------------------------
@pytest.mark.slow
def test_cornell_with_cache_matches_mitsuba(tmp_path):
    """The Cornell sample at 2048 samples with the cache: error against the Mitsuba reference
    (its noise removed) within the estimate's 0.8-1.25 band widened by the bias budget (0.3 % of
    mean L0), and the mean L0 within 0.3 %."""
    ref = np.load(ROOT / "bench" / "reference" / "cornell_17.npz")
    r = usdlightvol.bake(
        str(ROOT / "samples" / "cornell" / "cornell.usda"), output=str(tmp_path / "c.usda"), samples=2048
    )
    g = vdb.read(r.volumes[0].vdb_file)
    valid = g["validity"] > 0
    mean = ref["L0"][valid].mean()
    err = np.sqrt(max(np.mean((g["L0"][valid] - ref["L0"][valid]) ** 2) - np.mean(ref["L0_stderr"][valid] ** 2), 0))
    est = np.sqrt(np.mean(g["stderr"][valid] ** 2))
    print(f"Cornell, cache: measured L0 {err / mean:.4f}, estimated {est / mean:.4f}, cache {r.cache}")
    assert np.sqrt(max(err**2 - est**2, 0.0)) < 0.003 * mean  # bias under a third of 1 %
    assert abs(g["L0"][valid].mean() - mean) < 0.003 * mean


# -- the compiled lookup, the cell edge, the landing budget ---------------------------------------
def test_hash_lookup_matches_the_sorted_search():
    """The compiled hash table finds exactly the cells the sorted search finds (-1 elsewhere,
    including points outside the key grid), and take_rows is values[replicate % K, cell]."""
    rng = np.random.default_rng(5)
    p = rng.random((20000, 3)) * 40.0 - 5.0
    n = rng.normal(size=(20000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    c = cache.RadianceCache.empty(0.7, np.zeros(3), np.full(3, 30.0), 8)
    keys = c.keys_of(p[:3000], n[:3000])
    c.keys = np.unique(keys[keys >= 0])
    c.indirect = rng.random((8, len(c.keys), 3))
    assert np.any(c.keys_of(p, n) < 0)  # some points are beyond the grid
    want = cache.find(c.keys, c.keys_of(p, n))
    got = c.index_of(c.keys_of(p, n))
    assert np.array_equal(got, want) and 0.1 < np.mean(got >= 0) < 0.9
    cell = got[got >= 0]
    rep = rng.integers(0, 50, len(cell))
    assert np.array_equal(c.values(cell, rep), c.indirect[rep % 8, cell])
    assert len(c.index()) >= 2 * len(c.keys)  # at most half full


def test_cell_edge_follows_the_landing_distance_not_the_voxels():
    """Volumes of 4^3 and 12^3 voxels over the same room get the same cells: the edge is
    DISTANCE_FRACTION x the median distance to where the voxels' rays land (the room's scale),
    so finer voxels do not thin out the gather rays per cell."""
    scene, integ = _integrator(_furnace(), samples=64)
    coarse = cache.RadianceCache.build(integ, [_grid(4, 0.9) - scene.origin], cache.initial_cell_size(scene), seed=1)
    fine = cache.RadianceCache.build(integ, [_grid(12, 0.9) - scene.origin], cache.initial_cell_size(scene), seed=1)
    assert coarse.cell_size == pytest.approx(fine.cell_size, rel=0.05)
    # independently: the median distance from points filling the box [-0.9, 0.9]^3 to the walls
    # of [-1, 1]^3 along uniform directions
    rng = np.random.default_rng(0)
    o = rng.random((200000, 3)) * 1.8 - 0.9
    d = rng.normal(size=(200000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.min(np.where(d != 0, (np.sign(d) - o) / np.where(d != 0, d, 1.0), np.inf), axis=1)
    assert fine.cell_size == pytest.approx(cache.DISTANCE_FRACTION * np.median(t), rel=0.03)
    assert abs(len(coarse.keys) - len(fine.keys)) < 0.1 * len(fine.keys)


def test_landing_rays_are_capped_whatever_the_voxel_count():
    scene, integ = _integrator(_furnace(), samples=8)
    saved = cache.MAX_LANDING_RAYS
    try:
        cache.MAX_LANDING_RAYS = 1 << 13
        c = cache.RadianceCache.build(integ, [_grid(16, 0.9) - scene.origin], 0.5, seed=1)  # 4096 voxels
    finally:
        cache.MAX_LANDING_RAYS = saved
    assert c.stats.landing_rays == 1 << 13  # 2 per voxel would do: MIN_PER_VOXEL x 2048 voxels
    assert cache.MIN_PER_VOXEL * 2048 == 1 << 13


# -- light sampling alone after a cache hit ------------------------------------------------------
def _lit_room():
    """A closed room of albedo 0.6 with a large RectLight just under its ceiling: the walls near
    it see the light at grazing angles, where the MIS weights of its light samples are far from 1."""
    st = new_stage()
    cube(st, "/W/Room", size=4.0, inward=True, mat=material(st, "/W/M", (0.6, 0.6, 0.6)))
    rect = UsdLux.RectLight.Define(st, "/W/Panel")
    rect.CreateWidthAttr(3.0)
    rect.CreateHeightAttr(3.0)
    rect.CreateIntensityAttr(5.0)
    place(rect, (0.0, 1.9, 0.0), (-90.0, 0.0, 0.0))  # facing down
    return st


def test_light_sampling_alone_after_a_cache_hit_agrees_with_mis():
    """After a cache hit the path ends: with nee_alone the hit's light sample takes weight 1
    (no continuation ray to find the light), else MIS against one more segment.  Both are
    unbiased: over every probe the means agree within 3 combined standard errors, where a
    light sample still MIS-weighted without its segment would lose several percent."""
    scene, integ = _integrator(_lit_room(), samples=512, seed=2)
    assert integ.nee_alone
    pts = _grid(4, 1.5) - scene.origin
    integ = integ.with_cache(cache.RadianceCache.build(integ, [pts], 0.3, seed=1))
    out = {}
    saved = integ.nee_alone
    for alone in (True, False):
        integ.nee_alone = alone
        r0 = integ.tracer.rays
        out[alone] = integ.run(pts, "/probe"), integ.tracer.rays - r0
    integ.nee_alone = saved
    (a, rays_a), (m, rays_m) = out[True], out[False]
    se = se_of_mean(np.sqrt(a.se_L0**2 + m.se_L0**2))
    assert abs(a.L0.mean() - m.L0.mean()) < 3 * se
    assert se < 0.002 * m.L0.mean()
    assert rms(z_scores(a.L0, m.L0, a.se_L0, m.se_L0)) < 1.5
    assert rays_a < 0.85 * rays_m  # one closest-hit ray fewer per cached path


def test_light_sampling_alone_only_for_lights_sampled_by_solid_angle():
    scene, integ = _integrator(_lit_room(), samples=8)
    assert integ.nee_alone
    scene, integ = _integrator(_furnace(), samples=8)  # emissive walls, sampled by area
    assert not integ.nee_alone
    st = _lit_room()
    UsdLux.DiskLight.Define(st, "/W/Disk").CreateRadiusAttr(0.3)
    scene, integ = _integrator(st, samples=8)
    assert not integ.nee_alone
    scene, integ = _integrator(_lit_room(), samples=8, nee_alone=False)  # the option off
    assert not integ.nee_alone


def test_tighter_targets_get_more_gathers():
    """The cache's noise is a floor under the bake's error (it falls only with gathers), so a
    target below GATHER_TARGET scales the gathers by (GATHER_TARGET / target)^2, capped."""
    assert cache.gather_scale(None) == cache.gather_scale(0.0) == cache.gather_scale(0.05) == 1.0
    assert cache.gather_scale(cache.GATHER_TARGET) == 1.0
    assert cache.gather_scale(cache.GATHER_TARGET / 2) == pytest.approx(4.0)
    assert cache.gather_scale(1e-6) == cache.MAX_GATHER_SCALE
    scene, integ = _integrator(_furnace(), samples=8)
    pts = _grid(3, 0.8) - scene.origin
    one = cache.RadianceCache.build(integ, [pts], 0.3, seed=1)
    four = cache.RadianceCache.build(integ, [pts], 0.3, seed=1, gathers=4.0)
    assert one.stats.landing_rays == four.stats.landing_rays
    first = four.stats.gather_rays / one.stats.gather_rays
    assert 3.0 < first < 4.5  # (later generations find more cells)
    # the replicates' spread of a cell's direct value (a mean over its own rays) shrinks as
    # gathers^-1/2 (the indirect one faster: it also averages the cells its rays reach)
    common = np.intersect1d(one.keys, four.keys)
    sa = np.std(one.direct[:, np.searchsorted(one.keys, common), 0], axis=0).mean()
    sb = np.std(four.direct[:, np.searchsorted(four.keys, common), 0], axis=0).mean()
    assert 0.4 < sb / sa < 0.62
    si = np.std(four.indirect[:, np.searchsorted(four.keys, common), 0], axis=0).mean()
    assert si < np.std(one.indirect[:, np.searchsorted(one.keys, common), 0], axis=0).mean() * 0.62


def test_the_bake_gives_its_target_to_the_cache(tmp_path):
    st = _furnace(0.5)
    volume(st, "/W/Vol", size=(1.5, 1.5, 1.5), resolution=(3, 3, 3))
    path = tmp_path / "f.usda"
    st.GetRootLayer().Export(str(path))
    kw = dict(samples=8, max_samples=16, probes=False, force=True)
    loose = usdlightvol.bake(str(path), output=str(tmp_path / "a.usda"), target_error=0.05, **kw).cache
    tight = usdlightvol.bake(str(path), output=str(tmp_path / "b.usda"), target_error=0.005, **kw).cache
    fixed = usdlightvol.bake(str(path), output=str(tmp_path / "c.usda"), samples=8, probes=False).cache
    assert loose.landing_rays == tight.landing_rays == fixed.landing_rays
    assert loose.gather_rays == fixed.gather_rays
    assert 3.0 < tight.gather_rays / loose.gather_rays < 4.5
    # a time budget bounds the bake, and the cache's build is not in it: no finer cache then
    timed = usdlightvol.bake(
        str(path), output=str(tmp_path / "d.usda"), target_error=0.005, time_budget=30.0, **kw
    ).cache
    assert timed.gather_rays == loose.gather_rays
