"""The two-room sample (samples/tworooms): a lamp with baked shadows in room A lights room B
only through the doorway.  Everything is compared with the closed-form unoccluded sphere light
(the runtime model's formula) and with straight-line visibility through the doorway computed
from the sample's dimensions, both written out in bench/cases.py (shared with the benches)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

import usdlightvol
from tests.support.bench import cases
from usdlightvol.runtime import pointlights
from usdlightvol.store import vdb
from usdlightvol.store.shadowatlas import SHADOW_UVW_MIN, SHADOW_UVW_SCALE

tr = cases.tworooms  # samples/tworooms/make_tworooms.py


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tworooms")
    src = folder / "tworooms.usda"
    tr.make(src, fill=False)  # the lamp alone: baked SH are zero
    out = folder / "tworooms_lit.usda"
    result = usdlightvol.bake(str(src), output=str(out), samples=8)
    stage = Usd.Stage.Open(str(out))
    vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
    data = vdb.read(str(folder / "tworooms_lit.TwoRooms_LightVolume.vdb"))
    return result, stage, vol, data


def test_slot_mask_and_outputs_are_authored(baked):
    result, stage, vol, data = baked
    lamp = stage.GetPrimAtPath("/TwoRooms/Lights/Lamp")
    assert lamp.GetAttribute(pointlights.ATTR_SHADOW_SLOT).Get() == 0
    assert vol.GetAttribute(SHADOW_UVW_MIN).HasAuthoredValue() and vol.GetAttribute(SHADOW_UVW_SCALE).HasAuthoredValue()
    assert not [w for w in result.warnings if "shadow" in w]
    mask, err = data["shadow"][0]
    assert data["shadow_resolution"] == (24, 9, 12)
    assert np.all(np.isfinite(mask)) and mask.min() >= 0 and mask.max() <= 1
    assert np.all(np.isfinite(err)) and err.min() >= 0
    assert "0: /TwoRooms/Lights/Lamp" in data["metadata"]["shadowLights"]


def test_lamp_room_reads_the_unoccluded_value_and_the_other_room_is_dark(baked):
    _, stage, vol, data = baked
    p = cases.voxel_centres(vol, data["shadow_resolution"])
    L0, L1 = usdlightvol.evaluate_sh(stage, p)
    a0, a1 = cases.unoccluded(p)
    room_a = p[:, 0] < -tr.WALL
    assert np.all(np.abs(L0[room_a] - a0[room_a]) <= 0.02 * a0[room_a])
    assert np.all(np.abs(L1[room_a] - a1[room_a]) <= 0.02 * np.abs(a1[room_a]) + 1e-9 * a0[room_a, :, None])
    room_b = p[:, 0] > tr.WALL
    margin = np.zeros(len(p))
    margin[room_b] = cases.doorway_margin(p[room_b])
    dark = room_b & (margin < 0)
    lit = room_b & (margin > 0)
    assert dark.sum() > 500 and lit.sum() > 20
    assert np.all(L0[dark] <= 0.01 * a0[dark])  # the wall stops it
    assert np.all(np.abs(L0[lit] - a0[lit]) <= 0.02 * a0[lit])  # the doorway lets it through


def test_points_between_voxels_in_the_other_room(baked):
    """Trilinear reads at random points of room B a voxel or more from the wall and from the
    doorway's lit cone stay dark (within a voxel of the wall the mask blends across it)."""
    _, stage, vol, data = baked
    rng = np.random.default_rng(4)
    voxel = 1.0 / 3.0
    p = np.column_stack(
        [
            rng.uniform(tr.WALL + voxel, 4 - voxel / 2, 4000),
            rng.uniform(voxel / 2, 3 - voxel / 2, 4000),
            rng.uniform(-2 + voxel / 2, 2 - voxel / 2, 4000),
        ]
    )
    p = p[cases.doorway_margin(p) < -np.sqrt(3) * voxel]
    assert len(p) > 1000
    L0, _ = usdlightvol.evaluate_sh(stage, p)
    a0, _ = cases.unoccluded(p)
    assert np.all(L0 <= 0.01 * a0)


def test_blur_goes_to_the_atlas_and_the_vdb_stays_raw(baked, tmp_path):
    """shadow_blur=True: the VDB's mask is the same raw mask (same seed), and what evaluate
    reads at voxel centres is that mask through the [1, 2, 1] filter (half-float precision)."""
    from usdlightvol.store.shadowatlas import blur

    _, _, _, raw = baked
    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    out = tmp_path / "blurred.usda"
    usdlightvol.bake(str(src), output=str(out), samples=8, shadow_blur=True)
    data = vdb.read(str(tmp_path / "blurred.TwoRooms_LightVolume.vdb"))
    assert np.array_equal(data["shadow"][0][0], raw["shadow"][0][0])
    stage = Usd.Stage.Open(str(out))
    p = cases.voxel_centres(stage.GetPrimAtPath("/TwoRooms/LightVolume"), data["shadow_resolution"])
    L0, _ = usdlightvol.evaluate_sh(stage, p)
    a0, _ = cases.unoccluded(p)
    want = blur(data["shadow"][0][0][:, None].astype(np.float64), data["shadow_resolution"])[:, 0]
    assert np.abs(want - data["shadow"][0][0]).max() > 0.2  # the filter does something here
    assert np.allclose(L0[:, 0] / a0[:, 0], want, atol=2e-3)


def test_shadows_scale_sets_the_mask_resolution(tmp_path):
    """lightVolume:shadowsScale = 2: a 48 x 18 x 24 mask (twice the SH grid per axis), still
    dark behind the wall and unoccluded in the lamp's room at its own voxel centres."""
    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    stage = Usd.Stage.Open(str(src))
    stage.GetPrimAtPath("/TwoRooms/LightVolume").GetAttribute("lightVolume:shadowsScale").Set(2.0)
    stage.GetRootLayer().Save()
    out = tmp_path / "fine.usda"
    usdlightvol.bake(str(src), output=str(out), samples=8, shadow_samples=64)
    data = vdb.read(str(tmp_path / "fine.TwoRooms_LightVolume.vdb"))
    assert data["resolution"] == (24, 9, 12) and data["shadow_resolution"] == (48, 18, 24)
    lit = Usd.Stage.Open(str(out))
    vol = lit.GetPrimAtPath("/TwoRooms/LightVolume")
    assert tuple(vol.GetAttribute("lightVolume:shadows:resolution").Get()) == (48, 18, 24)
    p = cases.voxel_centres(vol, (48, 18, 24))
    L0, _ = usdlightvol.evaluate_sh(lit, p)
    a0, _ = cases.unoccluded(p)
    room_a, room_b = p[:, 0] < -tr.WALL, p[:, 0] > tr.WALL
    assert np.all(np.abs(L0[room_a] - a0[room_a]) <= 0.02 * a0[room_a])
    dark = np.zeros(len(p), bool)
    dark[room_b] = cases.doorway_margin(p[room_b]) < 0
    assert dark.sum() > 4000 and np.all(L0[dark] <= 0.01 * a0[dark])


def _private_copy(result, folder: Path) -> Path:
    """The baked two-room files copied into folder (tests that re-author them); the copy's layer."""
    import shutil

    src = Path(result.atlas_file).parent
    for f in src.iterdir():
        if f.is_file():
            shutil.copy2(f, folder / f.name)
    return folder / "tworooms_lit.usda"


def test_pack_keeps_the_shadow_masks(baked, tmp_path):
    """`usdlightvol pack` after an exposure change (and with the blur record removed, so the
    old atlas decides raw vs blurred) re-packs the mask with the SH: the lamp's room still reads
    the unoccluded value, the other room is still dark away from the doorway."""
    from usdlightvol.pipeline import repack
    from usdlightvol.store.shadowatlas import SHADOW_BLUR

    result, _, _, data = baked
    layer = _private_copy(result, tmp_path)
    stage = Usd.Stage.Open(str(layer))
    vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
    vol.GetAttribute("lightVolume:exposure").Set(1.0)
    assert vol.GetAttribute(SHADOW_BLUR).Get() is False  # the bake recorded it
    vol.RemoveProperty(SHADOW_BLUR)
    stage.GetRootLayer().Save()
    r = repack.pack(layer)
    assert r.volumes[0]["shadow"] == {"resolution": [24, 9, 12], "blur": False} and not r.warnings
    stage = Usd.Stage.Open(str(layer))
    vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
    assert vol.GetAttribute(SHADOW_BLUR).Get() is False
    p = cases.voxel_centres(vol, data["shadow_resolution"])
    L0, L1 = usdlightvol.evaluate_sh(stage, p)
    a0, a1 = cases.unoccluded(p)
    room_a, room_b = p[:, 0] < -tr.WALL, p[:, 0] > tr.WALL
    assert np.all(np.abs(L0[room_a] - a0[room_a]) <= 0.02 * a0[room_a])
    assert np.all(np.abs(L1[room_a] - a1[room_a]) <= 0.02 * np.abs(a1[room_a]) + 1e-9 * a0[room_a, :, None])
    margin = np.zeros(len(p))
    margin[room_b] = cases.doorway_margin(p[room_b])
    dark, lit = room_b & (margin < 0), room_b & (margin > 0)
    assert dark.sum() > 500 and lit.sum() > 20
    assert np.all(L0[dark] <= 0.01 * a0[dark])
    assert np.all(np.abs(L0[lit] - a0[lit]) <= 0.02 * a0[lit])
    # and the mask read back is the VDB's raw mask to half-float precision
    assert np.allclose(L0[:, 0] / a0[:, 0], data["shadow"][0][0], atol=2e-3)


@pytest.fixture(scope="module")
def baked_fill(tmp_path_factory):
    """The two-room sample with its baked ceiling panel (non-zero SH), baked at 8 samples."""
    folder = tmp_path_factory.mktemp("tworooms_fill")
    tr.make(folder / "tworooms.usda", fill=True)
    return usdlightvol.bake(str(folder / "tworooms.usda"), output=str(folder / "tworooms_lit.usda"), samples=8)


def test_pack_of_an_unchanged_stage_keeps_evaluate_and_exposure_scales_only_the_sh(baked_fill, tmp_path):
    from usdlightvol.pipeline import repack

    layer = _private_copy(baked_fill, tmp_path)
    rng = np.random.default_rng(5)
    p = rng.uniform([-3.9, 0.1, -1.9], [3.9, 2.9, 1.9], size=(4000, 3))
    n = rng.normal(size=(4000, 3))
    before = usdlightvol.evaluate(str(layer), p, n)
    L0b, _ = usdlightvol.evaluate_sh(str(layer), p)
    off = Usd.Stage.Open(str(layer))
    off.SetEditTarget(off.GetSessionLayer())
    off.GetPrimAtPath("/TwoRooms/Lights/Lamp").SetActive(False)  # the SH alone (session layer)
    sh0, _ = usdlightvol.evaluate_sh(off, p)
    del off
    assert sh0.max() > 0.1 and sh0.min() >= 0
    repack.pack(layer)
    after = usdlightvol.evaluate(str(layer), p, n)
    scale = np.abs(before).max(axis=1, keepdims=True)
    assert np.all(np.abs(after - before) <= 2**-10 * scale)  # half-float rounding of the texels
    stage = Usd.Stage.Open(str(layer))
    stage.GetPrimAtPath("/TwoRooms/LightVolume").GetAttribute("lightVolume:exposure").Set(1.0)
    stage.GetRootLayer().Save()
    repack.pack(layer)
    L0a, _ = usdlightvol.evaluate_sh(str(layer), p)
    assert np.all(np.abs(L0a - (L0b + sh0)) <= 2**-9 * (L0b + sh0) + 1e-6)  # SH x 2, the lamp as before


def test_pack_keeps_the_blur_the_bake_used(tmp_path):
    """A bake with shadow_blur: `pack` re-applies the blur to the VDB's raw mask, by the recorded
    lightVolume:atlas:shadowBlur and, without it, by what the old atlas holds."""
    from usdlightvol.pipeline import repack
    from usdlightvol.store.shadowatlas import SHADOW_BLUR, blur

    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    out = tmp_path / "blurred.usda"
    usdlightvol.bake(str(src), output=str(out), samples=8, shadow_samples=64, shadow_blur=True)
    data = vdb.read(str(tmp_path / "blurred.TwoRooms_LightVolume.vdb"))
    want = blur(data["shadow"][0][0][:, None].astype(np.float64), data["shadow_resolution"])[:, 0]
    assert np.abs(want - data["shadow"][0][0]).max() > 0.2
    for forget in (False, True):
        stage = Usd.Stage.Open(str(out))
        vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
        assert vol.GetAttribute(SHADOW_BLUR).Get() is True
        if forget:
            vol.RemoveProperty(SHADOW_BLUR)
            stage.GetRootLayer().Save()
        assert repack.pack(out).volumes[0]["shadow"]["blur"] is True
        stage = Usd.Stage.Open(str(out))
        p = cases.voxel_centres(stage.GetPrimAtPath("/TwoRooms/LightVolume"), data["shadow_resolution"])
        L0, _ = usdlightvol.evaluate_sh(stage, p)
        a0, _ = cases.unoccluded(p)
        assert np.allclose(L0[:, 0] / a0[:, 0], want, atol=2e-3)


def test_pack_keeps_the_atlas_mask_of_a_kept_volume_whose_vdb_has_none(tmp_path):
    """Baked unshadowed, then re-baked with bakedShadows on and the volume kept
    (lightVolume:bake = false): its mask is only in the atlas.  `pack` keeps that island, warns,
    and room B stays dark behind the wall."""
    from pxr import Sdf

    from usdlightvol.pipeline import repack

    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    stage = Usd.Stage.Open(str(src))
    stage.GetPrimAtPath("/TwoRooms/Lights/Lamp").GetAttribute("pointLightVolume:bakedShadows").Set(False)
    stage.GetRootLayer().Save()
    out = tmp_path / "lit.usda"
    usdlightvol.bake(str(src), output=str(out), samples=8)
    stage = Usd.Stage.Open(str(out))
    stage.GetPrimAtPath("/TwoRooms/Lights/Lamp").GetAttribute("pointLightVolume:bakedShadows").Set(True)
    stage.GetPrimAtPath("/TwoRooms/LightVolume").CreateAttribute("lightVolume:bake", Sdf.ValueTypeNames.Bool).Set(False)
    stage.GetRootLayer().Save()
    usdlightvol.bake(str(out), samples=8)  # in place, the volume's results kept
    assert "shadow" not in vdb.read(str(tmp_path / "lit.TwoRooms_LightVolume.vdb"))
    p = np.array([[2.0, 1.0, -1.5], [3.0, 2.0, -1.0], [-2.0, 1.0, 0.0]])  # behind the wall x2, lamp's room
    a0, _ = cases.unoccluded(p)
    before, _ = usdlightvol.evaluate_sh(str(out), p)
    assert np.all(before[:2] <= 0.01 * a0[:2]) and np.allclose(before[2], a0[2], rtol=0.02)
    r = repack.pack(out)
    assert len(r.warnings) == 1 and "old atlas's mask is kept" in r.warnings[0]
    after, _ = usdlightvol.evaluate_sh(str(out), p)
    assert np.array_equal(after, before)


def test_pack_keeps_the_atlas_mask_when_the_kept_vdb_has_an_older_one(tmp_path):
    """Baked with the lamp in room A, then the lamp moved to room B and re-baked with the volume
    kept: the atlas has the new mask, the .vdb the old one.  `pack` keeps the atlas's, warns."""
    from pxr import Gf, Sdf, UsdGeom

    from usdlightvol.pipeline import repack

    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    out = tmp_path / "lit.usda"
    usdlightvol.bake(str(src), output=str(out), samples=8, shadow_samples=64)
    stage = Usd.Stage.Open(str(out))
    UsdGeom.XformCommonAPI(stage.GetPrimAtPath("/TwoRooms/Lights/Lamp")).SetTranslate(Gf.Vec3d(2.5, 2.2, -1.0))
    stage.GetPrimAtPath("/TwoRooms/LightVolume").CreateAttribute("lightVolume:bake", Sdf.ValueTypeNames.Bool).Set(False)
    stage.GetRootLayer().Save()
    usdlightvol.bake(str(out), samples=8, shadow_samples=64)
    p = np.array([[-2.0, 1.0, -1.5], [-3.0, 2.0, -1.0], [2.0, 1.0, 0.0]])  # room A (dark now) x2, room B
    before, _ = usdlightvol.evaluate_sh(str(out), p)
    r = repack.pack(out)
    assert len(r.warnings) == 1 and "not the one in the atlas" in r.warnings[0]
    after, _ = usdlightvol.evaluate_sh(str(out), p)
    assert np.array_equal(after, before)
    assert np.all(after[:2] < 0.01 * after[2].max())
