"""One radiance cache per volume (pipeline/caches.py; issue 23, item 3): a volume's values at a
given seed do not depend on which other volumes the stage has, their order, or which are baked."""

from types import SimpleNamespace

import numpy as np
import pytest
from pxr import UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol.pipeline import caches, engines
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.transport import radiance_cache
from usdlightvol.transport.radiance_cache import CacheStats
from usdlightvol.usd.stage import open_stage
from usdlightvol.usd.volumes import voxel_centres


def _room(path, volumes):
    """A grey closed room 4 m wide with a lamp, and the light volumes (name, centre, size, res)."""
    st = new_stage(str(path))
    cube(st, "/W/Room", size=4.0, inward=True, mat=material(st, "/W/M", (0.6, 0.6, 0.6)))
    lamp = UsdLux.SphereLight.Define(st, "/W/Lamp")
    lamp.CreateIntensityAttr(30.0)
    lamp.CreateRadiusAttr(0.1)
    for name, centre, size, res in volumes:
        volume(st, f"/W/{name}", centre=centre, size=size, resolution=res)
    st.SetDefaultPrim(st.GetPrimAtPath("/W"))
    st.GetRootLayer().Save()
    return path


A = ("A", (-0.8, 0.0, 0.0), (1.5, 1.5, 1.5), (5, 5, 5))  # 125 voxels: a cache of its own
B = ("B", (1.0, 0.5, 0.5), (1.5, 1.5, 1.5), (6, 6, 6))
TINY = ("T", (1.0, -1.0, 1.0), (0.5, 0.5, 0.5), (2, 2, 2))


def _values(path, name):
    """(L0, L1, validity) of volume /W/name as baked beside the stage at `path`."""
    (f,) = path.parent.rglob(f"*W_{name}.vdb")
    data = vdb.read(str(f))
    return data["L0"], data["L1"], data["validity"]


def _bake(tmp_path, folder, vols, **kw):
    (tmp_path / folder).mkdir()
    src = _room(tmp_path / folder / "room.usda", vols)
    res = usdlightvol.bake(str(src), samples=16, seed=3, **kw)
    return src, res


@pytest.mark.parametrize("engine", ["threads", "processes", "processes building on demand"])
def test_adding_a_volume_leaves_another_volumes_values_bit_for_bit(tmp_path, monkeypatch, engine):
    if engine != "threads":  # forked processes even for this small bake
        monkeypatch.setattr(engines, "MIN_PROCESS_PATHS", 0)
    if engine == "processes building on demand":  # the children build the caches
        monkeypatch.setattr(caches, "PREBUILT", 0)
    kw = {"threads": 1} if engine == "threads" else {"threads": 2}
    alone, r1 = _bake(tmp_path, "alone", [A], **kw)
    both, r2 = _bake(tmp_path, "both", [A, B], **kw)
    a1, a2 = _values(alone, "A"), _values(both, "A")
    assert all(np.array_equal(x, y) for x, y in zip(a1, a2))  # L0 and L1, every voxel, every bit
    assert r1.cache.volumes == 1 and r2.cache.volumes == 2  # each volume built its own
    assert r1.cache.lookups[0] > 0 and r2.cache.lookups[0] > r1.cache.lookups[0]


def test_stage_order_and_a_tiny_volume_change_nothing(tmp_path):
    ab, r1 = _bake(tmp_path, "ab", [A, B])
    ba, r2 = _bake(tmp_path, "ba", [TINY, B, A])
    for name in ("A", "B"):
        assert all(np.array_equal(x, y) for x, y in zip(_values(ab, name), _values(ba, name)))
    assert r2.cache.volumes == 2  # the 8-voxel volume traced whole paths, with no cache
    assert r1.cache.cells == r2.cache.cells


def test_adding_a_volume_rebakes_only_it_and_equals_a_full_bake(tmp_path):
    inc, _ = _bake(tmp_path, "inc", [A])
    st = open_stage(str(inc))
    volume(st, "/W/B", centre=B[1], size=B[2], resolution=B[3])
    st.GetRootLayer().Save()
    again = usdlightvol.bake(str(inc), samples=16, seed=3)
    assert {v.path: (v.baked, v.reason) for v in again.volumes} == {
        "/W/A": (False, "unchanged"),  # its inputs hash does not see the new volume
        "/W/B": (True, "no earlier bake"),
    }
    full, _ = _bake(tmp_path, "full", [A, B])
    for name in ("A", "B"):
        assert all(np.array_equal(x, y) for x, y in zip(_values(inc, name), _values(full, name)))


# -- the cache source on its own ---------------------------------------------------------------
def _source(monkeypatch, vols, seed=7, threads=3, target=None):
    st = new_stage()
    cube(st, "/W/Room", size=4.0, inward=True, mat=material(st, "/W/M", (0.6, 0.6, 0.6)))
    for name, centre, size, res in vols:
        volume(st, f"/W/{name}", centre=centre, size=size, resolution=res)
    scene = read_scene(st)
    seen = []

    def build(cls, integ, points, h, seed, threads, gathers=1.0):
        seen.append((integ, points, h, seed, threads, gathers))
        return SimpleNamespace(stats=CacheStats(cells=10, gather_rays=100, unresolved=0.1, rays=5))

    monkeypatch.setattr(radiance_cache.RadianceCache, "build", classmethod(build))
    return scene, caches.VolumeCaches("integ", scene, seed, threads, target), seen


def test_each_volume_builds_from_its_own_voxels_and_seed(monkeypatch):
    scene, src, seen = _source(monkeypatch, [A, B, TINY], target=0.0025)
    vols = {v.path: v for v in scene.volumes}
    assert src.for_receiver("/W/T") is None and src.for_receiver("/nowhere") is None and not seen
    c = src.for_receiver("/W/A")
    assert src.for_receiver("/W/A") is c and len(seen) == 1  # built once
    integ, points, h, seed, threads, gathers = seen[0]
    a = vols["/W/A"]
    assert integ == "integ" and threads == 3 and gathers == pytest.approx(16.0)
    assert h == radiance_cache.initial_cell_size(scene)
    assert len(points) == 1 and np.array_equal(points[0], voxel_centres(a, 0, a.voxel_count, scene.origin))
    assert seed == caches.cache_seed(7, "/W/A") != caches.cache_seed(7, "/W/B") != caches.cache_seed(8, "/W/B")
    src.for_receiver("/W/B")
    assert seen[1][3] == caches.cache_seed(7, "/W/B") and len(seen[1][1][0]) == 216


def test_on_demand_caches_are_kept_up_to_kept_and_prebuilt_ones_always(monkeypatch):
    many = [(f"V{i}", (0.0, 0.0, 0.0), (1, 1, 1), (5, 5, 5)) for i in range(caches.KEPT + 3)]
    scene, src, seen = _source(monkeypatch, many)
    vols = sorted(scene.volumes, key=lambda v: v.path)
    src.prebuild(vols[:1])
    for v in vols[1:]:
        src.for_receiver(v.path)
    assert len(seen) == len(vols)
    src.for_receiver(vols[0].path)  # prebuilt: kept
    src.for_receiver(vols[-1].path)  # the latest: kept
    assert len(seen) == len(vols)
    src.for_receiver(vols[1].path)  # evicted long ago: built again, the same way
    assert len(seen) == len(vols) + 1 and seen[-1][3] == seen[1][3]


def test_volumes_without_a_cache_never_evict_one(monkeypatch):
    """Small volumes (no cache) asked between two asks of a big one: its cache stays built
    (they once took LRU places, so KEPT small volumes evicted it and it was built again)."""
    small = [(f"S{i}", (0.0, 0.0, 0.0), (1, 1, 1), (2, 2, 2)) for i in range(caches.KEPT + 2)]
    scene, src, seen = _source(monkeypatch, [A] + small)
    src.for_receiver("/W/A")
    for name, *_ in small:
        assert src.for_receiver(f"/W/{name}") is None
    src.for_receiver("/W/A")
    assert len(seen) == 1


def test_prebuild_stops_at_prebuilt(monkeypatch):
    many = [(f"V{i}", (0.0, 0.0, 0.0), (1, 1, 1), (5, 5, 5)) for i in range(caches.PREBUILT + 2)]
    scene, src, seen = _source(monkeypatch, many + [TINY])
    said = []
    src.prebuild(scene.volumes, said.append)
    assert len(seen) == caches.PREBUILT == len(said) and said[0].startswith("building the radiance cache of /W/")


def test_stats_sum_the_builds_and_a_childs_tally(monkeypatch):
    scene, src, _ = _source(monkeypatch, [A, B])
    assert src.stats is None
    src.for_receiver("/W/A").stats.lookups[:] = [3, 1]
    mark = src.mark()
    assert mark == (3, 1, 1)
    src.for_receiver("/W/B").stats.lookups[:] = [5, 0]
    tally = src.since(mark)
    assert (tally.found, tally.missed, len(tally.builds)) == (5, 0, 1) and tally.builds[0].lookups == [0, 0]
    parent = caches.VolumeCaches("integ", scene, 7)
    parent.merge(tally)
    s = src.stats
    assert (s.cells, s.volumes, s.rays, s.gather_rays, s.lookups) == (20, 2, 10, 200, [8, 1])
    assert s.unresolved == pytest.approx(0.1)
    assert parent.stats.lookups == [5, 0] and parent.stats.volumes == 1
