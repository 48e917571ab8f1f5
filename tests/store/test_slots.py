"""Shadow slots (slots.py): greedy colouring of overlapping shadowed lights with 4 slots."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import new_stage
from usdlightvol.runtime import pointlights
from usdlightvol.runtime.pointlights import PackedLight
from usdlightvol.store.slots import NO_SLOT, assign_lights, assign_slots


def _overlap(c, r):
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    o = d < r[:, None] + r[None]
    np.fill_diagonal(o, False)
    return o


def test_five_overlapping_lights_leave_exactly_one_without_a_slot():
    paths = [f"/L{i}" for i in range(5)]
    centres = np.array([[i * 0.3, 0, 0] for i in range(5)])
    ranges = np.array([3.0, 2.5, 2.0, 1.5, 1.0])
    slots, warnings = assign_slots(paths, centres, ranges)
    free = [p for p, s in slots.items() if s == NO_SLOT]
    assert free == ["/L4"]  # the smallest range loses
    assert sorted(s for s in slots.values() if s >= 0) == [0, 1, 2, 3]
    assert len(warnings) == 1 and warnings[0].startswith("/L4: no free shadow slot")
    assert all(p in warnings[0] for p in paths[:4])


def test_no_overlapping_pair_shares_a_slot_and_far_lights_reuse_slots():
    rng = np.random.default_rng(7)
    centres = rng.uniform(0, 30, (60, 3))
    ranges = rng.uniform(0.5, 4.0, 60)
    paths = [f"/L{i}" for i in range(60)]
    slots, warnings = assign_slots(paths, centres, ranges)
    s = np.array([slots[p] for p in paths])
    o = _overlap(centres, ranges)
    both = (s[:, None] >= 0) & (s[None] >= 0)
    assert not np.any(o & both & (s[:, None] == s[None]))  # overlapping lights never share
    assert len(warnings) == int((s < 0).sum())
    for i in np.nonzero(s < 0)[0]:  # only when all four are taken nearby
        assert set(s[o[i] & (s >= 0)]) == {0, 1, 2, 3}
    assert (s == 0).sum() > 4  # slot 0 reused by far-apart lights


def test_chain_reuses_the_first_slot():
    slots, warnings = assign_slots(
        ["/A", "/B", "/C"], np.array([[0, 0, 0], [3, 0, 0], [6, 0, 0.0]]), np.array([2.0, 2.0, 2.0])
    )
    assert slots == {"/A": 0, "/B": 1, "/C": 0} and warnings == []


def test_only_lights_asking_for_shadows_get_slots():
    lights = [
        PackedLight("point", np.zeros(3), np.ones(3), 5.0, path="/a", baked_shadows=True),
        PackedLight("point", np.zeros(3), np.ones(3), 5.0, path="/b"),
        PackedLight("point", np.ones(3), np.ones(3), 5.0, path="/c", baked_shadows=True),
    ]
    lights[1].shadow_slot = 2  # stale: cleared
    assert assign_lights(lights) == []
    assert [lt.shadow_slot for lt in lights] == [0, -1, 1]


def test_bake_warns_names_and_authors_the_slots(tmp_path):
    """Five shadowed lamps in range of each other over a floor: four slots authored, the fifth
    -1 with a warning naming it; evaluate still runs."""
    stage = new_stage(str(tmp_path / "five.usda"))
    floor = UsdGeom.Mesh.Define(stage, "/Floor")
    floor.CreatePointsAttr([(-3, 0, -3), (-3, 0, 3), (3, 0, 3), (3, 0, -3)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    for i in range(5):
        lamp = UsdLux.SphereLight.Define(stage, f"/Lamp{i}")
        UsdGeom.XformCommonAPI(lamp).SetTranslate(Gf.Vec3d(i * 0.5 - 1, 1.0, 0))
        lamp.CreateRadiusAttr(0.1)
        lamp.CreateIntensityAttr(10.0)
        prim = lamp.GetPrim()
        prim.AddAppliedSchema("PointLightVolumeAPI")
        prim.CreateAttribute("pointLightVolume:range", Sdf.ValueTypeNames.Float).Set(4.0 - 0.5 * i)
        prim.CreateAttribute("pointLightVolume:bakedShadows", Sdf.ValueTypeNames.Bool).Set(True)
    vol = UsdGeom.Xform.Define(stage, "/Vol")
    UsdGeom.XformCommonAPI(vol).SetTranslate(Gf.Vec3d(0, 1, 0))
    UsdGeom.XformCommonAPI(vol).SetScale(Gf.Vec3f(4, 2, 4))
    vol.GetPrim().AddAppliedSchema("LightVolumeAPI")
    vol.GetPrim().CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(False)
    vol.GetPrim().CreateAttribute("lightVolume:resolution", Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(4, 2, 4))
    stage.GetRootLayer().Save()
    out = tmp_path / "five_lit.usda"
    result = usdlightvol.bake(str(tmp_path / "five.usda"), output=str(out), samples=8, shadow_samples=16)
    lines = [w for w in result.warnings if "no free shadow slot" in w]
    assert len(lines) == 1 and lines[0].startswith("/Lamp4: ")
    baked = Usd.Stage.Open(str(out))
    slots = [baked.GetPrimAtPath(f"/Lamp{i}").GetAttribute(pointlights.ATTR_SHADOW_SLOT).Get() for i in range(5)]
    assert slots == [0, 1, 2, 3, -1]
    values = usdlightvol.evaluate(baked, np.array([[0.0, 0.5, 0.0]]), np.array([0.0, 1.0, 0.0]))
    assert np.all(np.isfinite(values)) and np.all(values > 0)
