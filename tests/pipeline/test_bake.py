"""End to end: bake, write-back modes, atomicity, and evaluate() against the VDB grids."""

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeError
from usdlightvol.runtime.evaluate import evaluate_sh
from usdlightvol.store import vdb
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume

SAMPLES = Path(__file__).resolve().parents[2] / "samples"


def _room(path: Path) -> Path:
    """A closed emissive-lit room with a small box and one light volume (fast to bake)."""
    st = new_stage(str(path), mpu=1.0)
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
    cube(st, "/World/Block", centre=(0.8, -1.5, 0.3), size=1.0, mat=material(st, "/World/R", (0.8, 0.2, 0.2)))
    light = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(light).SetTranslate((0, 1.5, 0))
    light.CreateRadiusAttr(0.2)
    light.CreateIntensityAttr(20.0)
    volume(st, "/World/Vol", size=(3.8, 3.8, 3.8), resolution=(5, 4, 3))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return path


def _files(d: Path):
    return sorted(p.name for p in d.iterdir())


def test_bake_to_new_layer_leaves_input_untouched(tmp_path):
    src = _room(tmp_path / "room.usda")
    before = src.read_bytes()
    out = tmp_path / "out" / "room_lit.usda"
    out.parent.mkdir()
    result = usdlightvol.bake(str(src), output=str(out), samples=64)
    assert src.read_bytes() == before
    assert result.voxels == 60 and result.rays > 0
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert list(layer.subLayerPaths) == ["../room.usda"]
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == 1.0 and layer.pseudoRoot.GetInfo("upAxis") == "Y"
    specs = []
    layer.Traverse("/", lambda p: specs.append(p) if p.IsPrimPath() else None)
    own = sorted(str(p) for p in specs if not str(p).startswith("/World/Vol/"))
    assert own == ["/World", "/World/Vol"]  # plus only the guides under the volume
    assert {str(p) for p in specs} >= {"/World/Vol/Probes", "/World/Vol/Grids"}
    assert all(layer.GetPrimAtPath(p).specifier == Sdf.SpecifierOver for p in own)
    attrs = set(layer.GetPrimAtPath("/World/Vol").attributes.keys())
    assert attrs and all(a.startswith("lightVolume:") for a in attrs)
    out_stage = Usd.Stage.Open(str(out))
    vol = out_stage.GetPrimAtPath("/World/Vol")
    assert vol.GetAttribute(schema.VDB_FILE).Get().path == "./room_lit.World_Vol.vdb"
    assert vol.GetAttribute(schema.ATLAS_FILE).Get().path == "./room_lit.lightvolumes.exr"
    assert tuple(vol.GetAttribute(schema.BAKED_RESOLUTION).Get()) == (5, 4, 3)
    assert vol.GetAttribute(schema.STAT_RAYS).Get() > 0
    assert _files(out.parent) == ["room_lit.World_Vol.vdb", "room_lit.lightvolumes.exr", "room_lit.usda"]


def test_evaluate_matches_vdb_at_voxel_centres(tmp_path):
    src = _room(tmp_path / "room.usda")
    out = tmp_path / "lit.usda"
    usdlightvol.bake(str(src), output=str(out), samples=64)
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/World/Vol")
    grids = vdb.read(prim.GetAttribute(schema.VDB_FILE).Get().resolvedPath)
    w2l = np.array(prim.GetAttribute(schema.WORLD_TO_LOCAL).Get()).reshape(4, 4)
    vol = LightVolume("/World/Vol", np.linalg.inv(w2l), grids["resolution"])
    L0, L1 = evaluate_sh(stage, vol.centres_world())
    scale = np.abs(grids["L0"]).max()
    assert np.allclose(L0, grids["L0"], atol=1e-3 * scale)
    assert np.allclose(L1, grids["L1"], atol=1e-3 * scale)
    n = np.tile([0.0, 1.0, 0.0], (len(L0), 1))
    shaded = usdlightvol.evaluate(stage, vol.centres_world(), n)
    assert np.allclose(shaded, grids["L0"] + grids["L1"][:, :, 1], atol=2e-3 * scale)
    assert np.all(usdlightvol.evaluate(stage, [[100.0, 0, 0]], [[0, 1.0, 0]]) == 0)


def test_bake_in_place_is_atomic_and_complete(tmp_path):
    src = _room(tmp_path / "room.usda")
    usdlightvol.bake(str(src), samples=32)
    st = Usd.Stage.Open(str(src))
    prim = st.GetPrimAtPath("/World/Vol")
    assert prim.GetAttribute(schema.VDB_FILE).Get().path == "./room.World_Vol.vdb"
    assert not [n for n in _files(tmp_path) if ".tmp-" in n]
    assert st.GetPrimAtPath("/World/Room")  # the rest of the layer is still there


def test_failed_bake_leaves_everything_untouched(tmp_path, monkeypatch):
    src = _room(tmp_path / "room.usda")
    before = src.read_bytes()
    names = _files(tmp_path)

    def boom(*a, **k):
        raise BakeError("simulated disk failure")

    monkeypatch.setattr(usdlightvol.pipeline.bake.Sdf.Layer, "Export", boom)  # fails after authoring
    with pytest.raises(BakeError, match="simulated"):
        usdlightvol.bake(str(src), samples=8)
    assert src.read_bytes() == before
    assert _files(tmp_path) == names
    # the process's cached layer is not left dirty either
    assert not Sdf.Layer.FindOrOpen(str(src)).dirty


def test_interrupted_bake_leaves_no_files(tmp_path, monkeypatch):
    src = _room(tmp_path / "room.usda")
    before = src.read_bytes()
    names = _files(tmp_path)
    real = usdlightvol.store.vdb.write

    def interrupt(*a, **k):
        real(*a, **k)
        raise KeyboardInterrupt

    monkeypatch.setattr(usdlightvol.store.vdb, "write", interrupt)
    with pytest.raises(KeyboardInterrupt):
        usdlightvol.bake(str(src), samples=8)
    assert src.read_bytes() == before and _files(tmp_path) == names


def test_bake_false_keeps_existing_results(tmp_path):
    src = _room(tmp_path / "room.usda")
    usdlightvol.bake(str(src), samples=16)
    vdb_file = tmp_path / "room.World_Vol.vdb"
    first = vdb.read(str(vdb_file))["L0"]
    st = Usd.Stage.Open(str(src))
    st.GetPrimAtPath("/World/Vol").CreateAttribute(schema.BAKE, Sdf.ValueTypeNames.Bool).Set(False)
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(src), samples=16, seed=99)
    assert [v.baked for v in result.volumes] == [False]
    assert np.array_equal(vdb.read(str(vdb_file))["L0"], first)
    st = Usd.Stage.Open(str(src))
    assert st.GetPrimAtPath("/World/Vol").GetAttribute(schema.UVW_MIN).Get() is not None


def test_live_stage_hook_authors_in_memory(tmp_path):
    src = _room(tmp_path / "room.usda")
    before = src.read_bytes()
    stage = Usd.Stage.Open(str(src))
    usdlightvol.bake(stage, samples=8)
    assert stage.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().path == "./room.World_Vol.vdb"
    assert src.read_bytes() == before  # the caller decides when to save
    assert stage.GetRootLayer().dirty


def test_probes_inside_geometry_are_filled(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    cube(st, "/Solid", centre=(0, -1.0, 0), size=1.9)  # swallows the lower middle voxels
    volume(st, "/Vol", size=(3.9, 3.9, 3.9), resolution=(4, 4, 4))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "s.usda"), samples=128)
    assert result.volumes[0].invalid > 0
    grids = vdb.read(str(tmp_path / "s.Vol.vdb"))
    assert grids["validity"].min() == 0.0
    bad = grids["validity"] == 0
    assert np.all(grids["L0"][bad] > 0.5)  # filled, not black
    assert np.all(np.isfinite(grids["L0"])) and np.all(np.isfinite(grids["L1"]))


def test_no_volumes_is_a_clear_error(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/Box")
    st.GetRootLayer().Save()
    with pytest.raises(BakeError, match="s.usda.*LightVolumeAPI"):
        usdlightvol.bake(str(tmp_path / "s.usda"))


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_courtyard_sample_bakes(tmp_path):
    src = tmp_path / "courtyard.usda"
    shutil.copy(SAMPLES / "courtyard" / "courtyard.usda", src)
    result = usdlightvol.bake(str(src), output=str(tmp_path / "lit.usda"), samples=16)
    v = result.volumes[0]
    assert v.resolution == (30, 12, 30)
    assert all(c > 0 for c in v.mean_L0) and v.mean_L0[2] > v.mean_L0[0]  # blue sky dominates


def test_point_light_volumes_are_packed_not_baked(tmp_path, monkeypatch):
    """The bundled point-light sample: runtime lights get packed attributes, are left out of
    the bake, and evaluate() adds them on top of the volume."""
    from usdlightvol.runtime import pointlights

    src = SAMPLES / "pointlights" / "pointlights.usda"
    out = tmp_path / "lit.usda"
    result = usdlightvol.bake(str(src), output=str(out), samples=16)
    assert len(result.point_lights) == 4
    stage = Usd.Stage.Open(str(out))
    packed = [pointlights.read_authored(stage.GetPrimAtPath(p)) for p in result.point_lights]
    assert sorted(p.kind for p in packed) == ["disk", "point", "rect", "spot"]
    scene = usdlightvol.scene.scene.read_scene(Usd.Stage.Open(str(src)))
    assert not set(result.point_lights) & {light.path for light in scene.lights}
    spot = next(p for p in packed if p.kind == "spot")
    below = spot.position + spot.direction * 0.5 * min(spot.range, 1.0)
    total = usdlightvol.evaluate(stage, [below], [-spot.direction])
    L0, L1 = evaluate_sh(stage, [below])
    p0, p1 = pointlights.evaluate_lights(packed, np.array([below]))
    monkeypatch.setattr(pointlights, "evaluate_lights", lambda lights, pts: (np.zeros((1, 3)), np.zeros((1, 3, 3))))
    v0, v1 = evaluate_sh(stage, [below])  # the volume alone
    assert np.all(p0 > 0) and np.all(v0 > 0)
    assert np.allclose(L0, v0 + p0) and np.allclose(L1, v1 + p1)
    assert total[0, 0] == pytest.approx((L0 + np.einsum("ncj,nj->nc", L1, [-spot.direction]))[0, 0])


def test_time_budget_stops_the_adaptive_bake(tmp_path):
    """(the adaptive mean against the truth: tests/accuracy/test_adaptive.py)"""
    src = _room(tmp_path / "room.usda")
    t0 = time.perf_counter()
    budget = usdlightvol.bake(
        str(src), output=str(tmp_path / "c.usda"), samples=32, time_budget=0.5, target_error=1e-6, max_samples=10**6
    )
    assert time.perf_counter() - t0 < 20 and budget.volumes[0].samples >= 32


def test_output_onto_a_layer_of_the_input_is_refused(tmp_path):
    src = _room(tmp_path / "room.usda")
    before = src.read_bytes()
    with pytest.raises(BakeError, match="layer of the input"):
        usdlightvol.bake(str(src), output=str(src), samples=4)
    assert src.read_bytes() == before


def test_failed_rename_restores_earlier_results(tmp_path, monkeypatch):
    src = _room(tmp_path / "room.usda")
    usdlightvol.bake(str(src), samples=8)  # earlier results in place
    snapshot = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = os.replace
    failed = []

    def flaky(a, b, *args, **kw):  # the layer's rename fails once, after the data files were renamed
        if ".tmp-" in str(a) and str(b).endswith("room.usda") and not failed:
            failed.append(b)
            raise OSError(28, "No space left on device", str(b))
        return real(a, b, *args, **kw)

    monkeypatch.setattr(usdlightvol.usd.writeback.os, "replace", flaky)
    with pytest.raises(BakeError, match="No space left"):
        usdlightvol.bake(str(src), samples=8, seed=5)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == snapshot


def test_volumes_whose_names_collide_get_their_own_files(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/World/Room", size=6.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/A_B", centre=(-1, 0, 0), resolution=(2, 2, 2))
    volume(st, "/World/A/B", centre=(1, 0, 0), resolution=(2, 2, 2))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "s.usda"), samples=4)
    files = {v.vdb_file for v in result.volumes}
    assert len(files) == 2 and all(Path(f).is_file() for f in files)


def test_stale_point_light_data_is_cleared(tmp_path):
    src = tmp_path / "p.usda"
    shutil.copy(SAMPLES / "pointlights" / "pointlights.usda", src)
    first = usdlightvol.bake(str(src), samples=4)
    hidden = first.point_lights[0]
    st = Usd.Stage.Open(str(src))
    UsdGeom.Imageable(st.GetPrimAtPath(hidden)).MakeInvisible()
    st.GetRootLayer().Save()
    second = usdlightvol.bake(str(src), samples=4)
    assert hidden not in second.point_lights
    layer = Sdf.Layer.FindOrOpen(str(src))
    assert not [n for n in layer.GetPrimAtPath(hidden).attributes.keys() if n.startswith("pointLightVolume:packed:")]


def test_failed_live_bake_restores_the_edit_target(tmp_path, monkeypatch):
    src = _room(tmp_path / "room.usda")
    stage = Usd.Stage.Open(str(src))
    usdlightvol.bake(stage, samples=4)
    before = stage.GetEditTarget().GetLayer().ExportToString()

    def boom(*a, **k):
        raise BakeError("simulated")

    monkeypatch.setattr(usdlightvol.store.atlas, "write", boom)
    with pytest.raises(BakeError):
        usdlightvol.bake(stage, samples=8, seed=3)
    assert stage.GetEditTarget().GetLayer().ExportToString() == before


def test_unsaved_edits_in_the_process_are_not_baked_over(tmp_path):
    src = _room(tmp_path / "room.usda")
    stage = Usd.Stage.Open(str(src))
    stage.DefinePrim("/World/UnsavedWork")
    with pytest.raises(BakeError, match="unsaved changes"):
        usdlightvol.bake(str(src), samples=4)
    assert stage.GetPrimAtPath("/World/UnsavedWork")


def test_output_never_overwrites_data_files_the_input_uses(tmp_path):
    src = _room(tmp_path / "room.usda")
    usdlightvol.bake(str(src), samples=4)  # room.lightvolumes.exr, room.World_Vol.vdb
    before = (tmp_path / "room.lightvolumes.exr").read_bytes()
    (tmp_path / "sub").mkdir()
    with pytest.raises(BakeError, match="input stage uses this file"):  # the same names in the same folder
        usdlightvol.bake(str(src), output=str(tmp_path / "sub" / "room.usda"), data_dir=str(tmp_path), samples=4)
    assert (tmp_path / "room.lightvolumes.exr").read_bytes() == before


def test_layers_of_one_folder_never_share_a_data_file(tmp_path):
    """room.usda and room.usdc (and room.usdc.usda) beside each other: each its own atlas and
    VDBs (issue 22, item 4: they shared room.lightvolumes.exr, and one layer read the other's)."""
    src = _room(tmp_path / "room.usda")
    usdlightvol.bake(str(src), samples=4)
    before = (tmp_path / "room.lightvolumes.exr").read_bytes()
    for name in ("room.usdc", "room.usdc.usda", "room.usd"):
        usdlightvol.bake(str(src), output=str(tmp_path / name), samples=8, seed=3)
        assert (tmp_path / f"{name}.lightvolumes.exr").is_file() and (tmp_path / f"{name}.World_Vol.vdb").is_file()
    assert (tmp_path / "room.lightvolumes.exr").read_bytes() == before


def test_dering_option_keeps_runtime_shading_non_negative(tmp_path):
    src = _room(tmp_path / "room.usda")
    out = tmp_path / "d.usda"
    result = usdlightvol.bake(str(src), output=str(out), samples=16, dering=True)
    stage = Usd.Stage.Open(str(out))
    grids = vdb.read(result.volumes[0].vdb_file)
    w2l = np.array(stage.GetPrimAtPath("/World/Vol").GetAttribute(schema.WORLD_TO_LOCAL).Get()).reshape(4, 4)
    pts = LightVolume("/World/Vol", np.linalg.inv(w2l), grids["resolution"]).centres_world()
    L0, L1 = evaluate_sh(stage, pts)
    assert np.allclose(L0, grids["L0"], rtol=2e-3, atol=1e-4)  # L0 untouched
    assert np.all(np.linalg.norm(L1, axis=2) <= L0 + 1e-3)  # |L1| <= L0 per channel
    n = np.random.default_rng(0).normal(size=(len(pts), 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert (usdlightvol.evaluate(stage, pts, n) >= -1e-3).all()
