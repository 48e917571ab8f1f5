"""Work units: bit-identical results however they are scheduled (order, threads, a Dask cluster)."""

import shutil

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeError
from usdlightvol.pipeline import workunits
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import atlas, vdb
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer

SAMPLES = 256  # blocks of 256 voxels: the 12x10x9 volume has 5 blocks


def _stage(path=None, first=False):
    st = new_stage(str(path) if path else None)
    if first:  # another volume ahead of the others in stage order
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
    asm = workunits.VolumeResults(vol)
    for u in units:
        asm.add(workunits.run_unit(integ, vol, scene.origin, u, threads))
    assert asm.done
    return asm.res


def test_units_in_any_order_and_threads_are_bit_identical():
    scene = read_scene(_stage())
    vol = scene.volumes[0]
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), SAMPLES, seed=4, threads=1)
    b = workunits.block_voxels(integ.samples)
    assert vol.voxel_count > 4 * b  # several blocks, so the split matters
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


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_dask_live_stage_is_shipped_to_workers(tmp_path, cluster):
    """A DCC's in-memory stage (no file) is flattened and shipped once per worker."""
    st1, st2 = _stage(), _stage()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    r1 = usdlightvol.bake(st1, data_dir=str(tmp_path / "a"), samples=64, seed=1, probes=False)
    r2 = usdlightvol.bake(st2, data_dir=str(tmp_path / "b"), samples=64, seed=1, probes=False, scheduler=cluster)
    for v1, v2 in zip(r1.volumes, r2.volumes):
        assert np.array_equal(_grids(v1.vdb_file)["L0"], _grids(v2.vdb_file)["L0"])


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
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
        assert v1.samples == v2.samples and v1.samples > 32  # some voxels took more rounds


def test_cli_scheduler_flag_reaches_the_bake(tmp_path, capsys):
    from usdlightvol import cli

    _stage(tmp_path / "s.usda")
    assert cli.main(["bake", str(tmp_path / "s.usda"), "--scheduler", "local:0", "-q", "--samples", "8"]) == 1
    assert "local:N needs a worker count N >= 1" in capsys.readouterr().err


# -- one assembly: a farm bake is the local bake (issue 21's drift bugs) -----------------------------
def _card_stage(path):
    """A sun over a floor, a rect light beside it, and between the sun and a volume a cut-out
    card (UsdPreviewSurface opacity 0 under opacityThreshold 0.5: the tracer's surface data
    makes it transparent; without it the card is opaque)."""
    from pxr import Gf, Sdf, UsdShade

    from tests.support.scenes import quad

    st = new_stage(str(path))
    quad(st, "/World/Floor", (0, 0, 0), 3.0, 1, True, material(st, "/World/Grey", (0.5, 0.5, 0.5)))
    card = UsdShade.Material.Define(st, "/World/Cut")
    sh = UsdShade.Shader.Define(st, "/World/Cut/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.8, 0.8, 0.8))
    sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(0.0)
    sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(0.5)
    card.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    quad(st, "/World/Card", (0, 1.5, 0), 1.0, 1, False, card, double_sided=True)
    sun = UsdLux.DistantLight.Define(st, "/World/Sun")
    sun.CreateIntensityAttr(20000.0)
    UsdGeom.XformCommonAPI(sun).SetRotate((-90, 0, 0))  # shining straight down
    rect = UsdLux.RectLight.Define(st, "/World/Rect")
    rect.CreateWidthAttr(0.6)
    rect.CreateHeightAttr(0.6)
    rect.CreateIntensityAttr(5.0)
    UsdGeom.XformCommonAPI(rect).SetTranslate((1.5, 1.0, 0))
    UsdGeom.XformCommonAPI(rect).SetRotate((0, 90, 0))
    volume(st, "/World/Under", centre=(0, 0.6, 0), size=(1.2, 0.8, 1.2), resolution=(4, 3, 4))
    st.GetRootLayer().Save()
    return path


def _bake_grids(path, **kw):
    r = usdlightvol.bake(str(path), probes=False, seed=3, **kw)
    return r, {v.path: _grids(v.vdb_file) for v in r.volumes}


def _same(a, b):
    assert a.keys() == b.keys()
    for p in a:
        assert a[p].keys() == b[p].keys()
        for k in a[p]:
            assert np.array_equal(a[p][k], b[p][k]), (p, k)


@pytest.mark.parametrize(
    "options",
    [
        dict(samples=64),  # a fixed count
        dict(max_samples=512),  # the default: to 1 %
        dict(samples=64, mis=False, spherical_rect_min_solid_angle=1e9),
    ],
    ids=["fixed", "default-target", "techniques"],
)
def test_farm_bake_is_bit_identical_to_local(tmp_path, cluster, options):
    """The same stage on a Dask cluster of two worker processes and in this process: every grid
    bit for bit the same, for a cut-out card (the surface data reaches the workers), the
    default error-targeted bake (no samples given) and technique switches set from the API."""
    local, farm = tmp_path / "local", tmp_path / "farm"
    local.mkdir()
    farm.mkdir()
    _card_stage(local / "card.usda")
    shutil.copy(local / "card.usda", farm / "card.usda")
    r1, g1 = _bake_grids(local / "card.usda", **options)
    r2, g2 = _bake_grids(farm / "card.usda", scheduler=cluster, **options)
    _same(g1, g2)
    assert r1.rays == r2.rays > 0 and r1.options == r2.options


def test_technique_switches_change_the_bake_and_its_hash(tmp_path):
    """mis and the rect lights' threshold are bake options: they change the numbers, are
    recorded (BakeResult.options, lightVolume:stats:options) and are part of the inputs hash, so
    re-baking with MIS back on over a MIS-off bake re-bakes instead of keeping the old values."""
    path = _card_stage(tmp_path / "card.usda")
    off, g_off = _bake_grids(path, samples=64, mis=False)
    assert off.options["mis"] is False and off.volumes[0].reason == "no earlier bake"
    baked = Usd.Stage.Open(str(path))
    text = baked.GetPrimAtPath("/World/Under").GetAttribute("lightVolume:stats:options").Get()
    assert "mis=off" in text and "cache=on" in text and "samples=64" in text
    on, g_on = _bake_grids(path, samples=64)
    assert on.volumes[0].baked and on.volumes[0].reason == "changed: settings"
    assert not np.array_equal(g_off["/World/Under"]["L0"], g_on["/World/Under"]["L0"])
    again = usdlightvol.bake(str(path), probes=False, seed=3, samples=64)
    assert not again.volumes[0].baked and again.volumes[0].reason == "unchanged"


def test_unchanged_rebake_builds_no_tracer(tmp_path, monkeypatch):
    """An incremental re-bake that keeps every volume builds nothing of the assembly: no BVH."""
    from usdlightvol.pipeline import assembly

    path = _card_stage(tmp_path / "card.usda")
    built = []
    real = assembly.Tracer

    def spy(*a, **k):
        built.append(1)
        return real(*a, **k)

    monkeypatch.setattr(assembly, "Tracer", spy)
    usdlightvol.bake(str(path), samples=16, probes=False)
    assert built == [1]
    r = usdlightvol.bake(str(path), samples=16, probes=False)
    assert not r.volumes[0].baked and built == [1]


def test_a_copied_shot_folder_keeps_its_results(tmp_path):
    """The inputs hash takes texture paths relative to the layer: the same shot in another
    folder is unchanged (nothing re-bakes), and a texture edited there is a change."""
    from tests.support.scenes import textured_material, write_image

    shot = tmp_path / "a" / "shot"
    shot.mkdir(parents=True)
    path = _card_stage(shot / "card.usda")
    write_image(shot / "floor.exr", np.full((4, 4, 3), 0.4, np.float32))
    st = Usd.Stage.Open(str(path))
    from pxr import UsdShade

    UsdShade.MaterialBindingAPI(st.GetPrimAtPath("/World/Floor")).Bind(
        textured_material(st, "/World/Tex", "./floor.exr")
    )
    st.GetRootLayer().Save()
    first = usdlightvol.bake(str(path), samples=16, probes=False)
    assert first.volumes[0].baked
    copy = tmp_path / "b" / "shot"
    shutil.copytree(shot, copy)
    kept = usdlightvol.bake(str(copy / "card.usda"), samples=16, probes=False)
    assert [v.reason for v in kept.volumes] == ["unchanged"]
    write_image(copy / "floor.exr", np.full((4, 4, 3), 0.9, np.float32))
    changed = usdlightvol.bake(str(copy / "card.usda"), samples=16, probes=False)
    assert changed.volumes[0].baked and "geometry" in changed.volumes[0].reason


@pytest.mark.slow  # a local Dask cluster started by a CLI process: ~10 s of start-up
def test_cli_farm_bake_prints_no_dask_lines_as_its_own(tmp_path):
    """`bake --scheduler local:2`: Dask's log lines are not printed as usdlightvol warnings."""
    import subprocess
    import sys

    path = _card_stage(tmp_path / "card.usda")
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "usdlightvol.cli",
            "bake",
            str(path),
            "--samples",
            "16",
            "--scheduler",
            "local:2",
            "--no-probes",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    ours = [line for line in p.stderr.splitlines() if line.startswith("usdlightvol: warning:")]
    dask = [line for line in ours if any(w in line.lower() for w in ("tcp://", "worker", "nanny", "scheduler"))]
    assert not dask and all("approximated" in line for line in ours), ours
