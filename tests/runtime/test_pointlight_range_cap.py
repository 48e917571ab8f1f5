"""A point light volume's range is capped where its square still fits a float32 (the packed
pointLightVolume:packed:rangeSquared is a float), without an overflow warning."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from usdlightvol.runtime import pointlights
from usdlightvol.runtime.pointlights import MAX_RANGE_SQUARED, PackedLight

FLT_MAX = float(np.finfo(np.float32).max)


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("rng", [1e19, 1e20, 1e30, 1e200])
def test_huge_ranges_are_capped_without_a_warning(rng):
    q = PackedLight("point", np.zeros(3), np.ones(3), rng, size=0.1).quantised()
    assert MAX_RANGE_SQUARED == FLT_MAX
    want = min(rng, np.sqrt(FLT_MAX))
    assert q.range == pytest.approx(want, rel=1e-7)
    assert np.isfinite(np.float32(q.range**2))  # the packed value fits


@pytest.mark.filterwarnings("error")
def test_ordinary_ranges_are_only_rounded_to_float32():
    for rng in (0.0, 0.3, 8.0, 1234.5678):
        q = PackedLight("point", np.zeros(3), np.ones(3), rng, size=0.1).quantised()
        assert q.range == np.sqrt(float(np.float32(rng * rng)))


@pytest.mark.filterwarnings("error")
def test_a_stage_light_with_a_huge_range_packs_and_reads_back(tmp_path):
    """Authored pointLightVolume:range = 1e30: packed, authored as a finite float32
    rangeSquared, read back, and evaluated (the window is 1 everywhere near the light)."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "far.usda"))
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    lamp = UsdLux.SphereLight.Define(stage, "/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate(Gf.Vec3d(0.0, 2.0, 0.0))
    lamp.CreateRadiusAttr(0.1)
    lamp.CreateIntensityAttr(100.0)
    prim = lamp.GetPrim()
    prim.AddAppliedSchema("PointLightVolumeAPI")
    prim.CreateAttribute("pointLightVolume:range", Sdf.ValueTypeNames.Float).Set(1e30)
    stage.GetRootLayer().Save()
    (packed,) = pointlights.pack_stage(stage)
    assert packed.range == pytest.approx(np.sqrt(FLT_MAX), rel=1e-7)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    pointlights.author(layer, packed, "/Lamp")
    stage.GetSessionLayer().TransferContent(layer)
    back = pointlights.read_authored(stage.GetPrimAtPath("/Lamp"))
    assert np.isfinite(back.range) and back.range == pytest.approx(packed.range, rel=1e-6)
    p = np.array([[0.0, 0.0, 0.0], [3.0, 2.0, 0.0]])
    L0, _ = pointlights.evaluate_lights([back], p, dtype=np.float64)
    d2 = np.array([4.0, 9.0])
    assert np.allclose(L0[:, 0], 0.5 * 0.01 / d2 * 100.0, rtol=1e-5)  # L s^2 / (2 d^2), window 1
