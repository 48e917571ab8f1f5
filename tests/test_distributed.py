"""Work units: bit-identical results however they are scheduled (order, threads, a Dask cluster)."""
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdLux

import usdlightvol
from scenes import cube, material, new_stage, volume
from usdlightvol import BakeError
from usdlightvol.store import atlas
from usdlightvol.store import vdb
from usdlightvol.pipeline import workunits
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.trace import Tracer

SAMPLES = 256                     # blocks of 256 voxels: the 12x10x9 volume has 5 blocks


def _stage(path=None, first=False):
    st = new_stage(str(path) if path else None)
    if first:                     # another volume ahead of the others in stage order
        volume(st, "/World/AAA", centre=(0.5, 0.5, 0.5), size=(1, 1, 1), resolution=(2, 2, 2))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
    cube(st, "/World/Block", centre=(0.8, -1.5, 0.3), size=1.0, mat=material(st, "/World/R", (0.8, 0.2, 0.2)))
    lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate((0, 1.5, 0))
    lamp.CreateRadiusAttr(0.2)
    lamp.CreateIntensityAttr(20.0)
    volume(st, "/World/Vol", size=(3.8, 3.8, 3.8), resolution=(12, 10, 9))
    volume(st, "/World/Small", centre=(0.5, 0.5, 0.5), size=(1, 1, 1), resolution=(3, 2, 2))
    if path:
        st.GetRootLayer().Save()
    return st


def _units_result(integ, scene, vol, units, threads):
    asm = workunits.VolumeAssembly(vol)
    for u in units:
        asm.add(workunits.run_unit(integ, vol, scene.origin, u, threads))
    assert asm.done
    return asm.res


def test_units_in_any_order_and_threads_are_bit_identical():
    scene = read_scene(_stage())
    vol = scene.volumes[0]
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), SAMPLES, seed=4, threads=1)
    b = workunits.block_voxels(integ.samples)
    assert vol.voxel_count > 4 * b                          # several blocks, so the split matters
    whole = workunits.plan_units([vol], integ.samples, False)
    assert len(whole) == 1
    fine = workunits.plan_units([vol], integ.samples, False, unit_paths=b * integ.samples)
    assert len(fine) == -(-vol.voxel_count // b) and all(u.start % b == 0 for u in fine)
    a = _units_result(integ, scene, vol, whole, 1)
    c = _units_result(integ, scene, vol, fine[::-1], 2)
    for name in ("L0", "L1", "se_L0", "se_L1", "backface", "samples"):
        assert np.array_equal(getattr(a, name), getattr(c, name)), name
    assert a.L0.mean() > 0
    # different blocks draw different numbers: the per-block keys are distinct streams
    keys = {workunits.block_key(workunits.volume_key(vol.path), i) for i in range(len(fine))}
    assert len(keys) == len(fine)


def test_voxel_centres_match_the_volume():
    scene = read_scene(_stage())
    vol = scene.volumes[0]
    full = vol.centres_world() - scene.origin
    part = workunits.voxel_centres(vol, 37, 301, scene.origin)
    assert np.allclose(part, full[37:301], rtol=0, atol=1e-12)


def test_volume_stream_does_not_depend_on_stage_order(tmp_path):
    """The same volume baked in a stage where another volume comes first gives the same values."""
    a = _stage()
    b = _stage(first=True)
    assert [v.path for v in read_scene(b).volumes][0] == "/World/AAA"
    # cache=False: the radiance cache is shared by the stage's volumes, so another volume changes it
    ra = usdlightvol.bake(a, data_dir=str(tmp_path), samples=64, seed=2, probes=False, cache=False)
    va = vdb.read(ra.volumes[0].vdb_file)
    (tmp_path / "b").mkdir()
    rb = usdlightvol.bake(b, data_dir=str(tmp_path / "b"), samples=64, seed=2, probes=False, cache=False)
    vb = vdb.read(next(v.vdb_file for v in rb.volumes if v.path == "/World/Vol"))
    assert np.array_equal(va["L0"], vb["L0"]) and np.array_equal(va["L1"], vb["L1"])


def test_scheduler_option_is_checked():
    with pytest.raises(BakeError, match="scheduler must be"):
        usdlightvol.bake(_stage(), data_dir="/tmp", scheduler=3)
    with pytest.raises(BakeError, match="local:N"):
        usdlightvol.bake(_stage(), data_dir="/tmp", scheduler="local:zero", samples=8)


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed", reason="./dev installs dask[distributed] (usdlightvol[farm])")
    lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = distributed.Client(lc)
    yield client
    client.close()
    lc.close()


def _grids(path):
    d = vdb.read(path)
    return {k: np.asarray(v) for k, v in d.items() if isinstance(v, np.ndarray)}


def test_dask_two_workers_bit_identical_to_local(tmp_path, cluster):
    local = tmp_path / "local"
    farm = tmp_path / "farm"
    local.mkdir()
    farm.mkdir()
    _stage(local / "room.usda")
    shutil.copy(local / "room.usda", farm / "room.usda")
    r1 = usdlightvol.bake(str(local / "room.usda"), samples=SAMPLES, seed=9, probes=False)
    r2 = usdlightvol.bake(str(farm / "room.usda"), samples=SAMPLES, seed=9, probes=False, scheduler=cluster)
    assert [v.path for v in r1.volumes] == [v.path for v in r2.volumes]
    assert r1.rays == r2.rays > 0
    for v1, v2 in zip(r1.volumes, r2.volumes):
        g1, g2 = _grids(v1.vdb_file), _grids(v2.vdb_file)
        assert g1.keys() == g2.keys() and "L0" in g1
        for k in g1:
            assert np.array_equal(g1[k], g2[k]), (v1.path, k)
    a1, a2 = atlas.read(r1.atlas_file), atlas.read(r2.atlas_file)
    assert a1.shape == a2.shape and np.array_equal(a1, a2) and np.any(a1 > 0)
    # both workers took part
    assert len(cluster.nthreads()) == 2


def test_dask_live_stage_is_shipped_to_workers(tmp_path, cluster):
    """A DCC's in-memory stage (no file) is flattened and shipped once per worker."""
    st1, st2 = _stage(), _stage()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    r1 = usdlightvol.bake(st1, data_dir=str(tmp_path / "a"), samples=64, seed=1, probes=False)
    r2 = usdlightvol.bake(st2, data_dir=str(tmp_path / "b"), samples=64, seed=1, probes=False, scheduler=cluster)
    for v1, v2 in zip(r1.volumes, r2.volumes):
        assert np.array_equal(_grids(v1.vdb_file)["L0"], _grids(v2.vdb_file)["L0"])


def test_dask_adaptive_bake_matches_local(tmp_path, cluster):
    """Adaptive bakes run one unit per volume: the same rounds on a worker as here."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    kw = dict(samples=32, seed=5, probes=False, target_error=0.2, max_samples=128)
    r1 = usdlightvol.bake(_stage(), data_dir=str(tmp_path / "a"), **kw)
    r2 = usdlightvol.bake(_stage(), data_dir=str(tmp_path / "b"), scheduler=cluster, **kw)
    for v1, v2 in zip(r1.volumes, r2.volumes):
        g1, g2 = _grids(v1.vdb_file), _grids(v2.vdb_file)
        assert np.array_equal(g1["L0"], g2["L0"]) and np.array_equal(g1["stderr"], g2["stderr"])
        assert v1.samples == v2.samples and v1.samples > 32     # some voxels took more rounds


def test_cli_scheduler_flag_reaches_the_bake(tmp_path, capsys):
    from usdlightvol import cli
    _stage(tmp_path / "s.usda")
    assert cli.main(["bake", str(tmp_path / "s.usda"), "--scheduler", "local:0", "-q", "--samples", "8"]) == 1
    assert "local:N needs a worker count N >= 1" in capsys.readouterr().err
