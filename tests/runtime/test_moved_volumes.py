"""Volumes moved or rotated after their bake keep their lighting (bakedRotation)."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support import scenes
from usdlightvol.runtime import blend
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume

POSE_B = {"translate": (3.0, 0.5, -2.0), "rotate": (20.0, 40.0, 0.0)}


def _rig(path, pose=None):
    """A 'vehicle': floor, lamp and light volume under one Xform, posed as a whole."""
    stage = scenes.new_stage(str(path))
    rig = UsdGeom.Xform.Define(stage, "/Rig")
    if pose:
        scenes.place(rig, pose["translate"], pose["rotate"])
    scenes.quad(stage, "/Rig/Floor", (0, 0, 0), 1.0, 1, True, scenes.material(stage, "/M", (0.6, 0.5, 0.4)))
    lamp = scenes.place(UsdLux.SphereLight.Define(stage, "/Rig/Lamp"), (0.5, 1.5, 0.2))
    lamp.CreateRadiusAttr(0.1)
    lamp.CreateIntensityAttr(100.0)
    lamp.CreateColorAttr(Gf.Vec3f(1.0, 0.8, 0.6))
    scenes.volume(stage, "/Rig/Volume", (0.0, 0.6, 0.0), (1.6, 1.0, 1.6), resolution=(4, 3, 4))
    stage.GetRootLayer().Save()
    return path


def _voxel_centres(stage):
    prim = stage.GetPrimAtPath("/Rig/Volume")
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim)).reshape(4, 4)
    return LightVolume("/Rig/Volume", world, (4, 3, 4)).centres_world()


def test_rotation_of_removes_scale_and_keeps_mirrors():
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    m = np.diag([2.0, 0.5, 3.0]) @ q  # row vectors: scale, then rotate
    assert np.allclose(blend.rotation_of(m), q, atol=1e-12)
    mirror = np.diag([-1.0, 1.0, 1.0]) @ q
    assert np.allclose(blend.rotation_of(mirror), mirror)


def test_moved_volume_matches_a_rebake_in_place(tmp_path):
    baked = tmp_path / "a_lit.usda"
    ra = usdlightvol.bake(str(_rig(tmp_path / "a.usda")), output=str(baked), samples=256, probes=False)
    rb = usdlightvol.bake(
        str(_rig(tmp_path / "b.usda", POSE_B)), output=str(tmp_path / "b_lit.usda"), samples=256, probes=False
    )
    moved = Usd.Stage.Open(str(baked))
    scenes.place(UsdGeom.Xform(moved.GetPrimAtPath("/Rig")), POSE_B["translate"], POSE_B["rotate"])
    rebaked = Usd.Stage.Open(str(tmp_path / "b_lit.usda"))
    pts = _voxel_centres(rebaked)
    assert np.allclose(pts, _voxel_centres(moved), atol=1e-9)  # same probes in world space
    n = np.random.default_rng(0).normal(size=(len(pts), 3))
    want = usdlightvol.evaluate(rebaked, pts, n)
    got = usdlightvol.evaluate(moved, pts, n)
    mean = np.abs(want).mean()
    rms = np.sqrt(np.mean((got - want) ** 2)) / mean
    # the two bakes' estimated errors (relative to mean L0) combined; L0 + dot(L1, n) mixes both
    est = np.hypot(
        np.hypot(ra.volumes[0].error_L0, ra.volumes[0].error_L1),
        np.hypot(rb.volumes[0].error_L0, rb.volumes[0].error_L1),
    )
    print(f"moved vs re-baked: RMS {100 * rms:.2f}% of the mean, estimated bake error {100 * est:.2f}%")
    assert rms < 3.0 * est, (rms, est)
    # without the L1 rotation (baked rotation = the current one) the lighting would be wrong
    prim = moved.GetPrimAtPath("/Rig/Volume")
    current = blend.rotation_of(np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim)).reshape(4, 4))
    prim.GetAttribute(schema.BAKED_ROTATION).Set(Gf.Matrix3d(*current.ravel()))
    wrong = usdlightvol.evaluate(moved, pts, n)
    wrong_rms = np.sqrt(np.mean((wrong - want) ** 2)) / mean
    print(f"without the L1 rotation: RMS {100 * wrong_rms:.2f}%")
    assert wrong_rms > 4 * rms


def test_bake_authors_the_baked_rotation(tmp_path):
    out = tmp_path / "b_lit.usda"
    usdlightvol.bake(str(_rig(tmp_path / "b.usda", POSE_B)), output=str(out), samples=8, probes=False)
    stage = Usd.Stage.Open(str(out))
    prim = stage.GetPrimAtPath("/Rig/Volume")
    rot = np.array(prim.GetAttribute(schema.BAKED_ROTATION).Get()).reshape(3, 3)
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim)).reshape(4, 4)
    unit = world[:3, :3] / np.linalg.norm(world[:3, :3], axis=1, keepdims=True)  # no shear here
    assert np.allclose(rot, unit, atol=1e-9)
    assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_an_animated_volume_carries_its_lighting_at_each_time(tmp_path):
    baked = tmp_path / "a_lit.usda"
    usdlightvol.bake(str(_rig(tmp_path / "a.usda")), output=str(baked), samples=8, probes=False)
    posed = Usd.Stage.Open(str(baked))
    scenes.place(UsdGeom.Xform(posed.GetPrimAtPath("/Rig")), POSE_B["translate"], POSE_B["rotate"])
    animated = Usd.Stage.Open(str(baked))
    api = UsdGeom.XformCommonAPI(animated.GetPrimAtPath("/Rig"))
    api.SetTranslate(Gf.Vec3d(0, 0, 0), Usd.TimeCode(0))
    api.SetRotate(Gf.Vec3f(0, 0, 0), UsdGeom.XformCommonAPI.RotationOrderXYZ, Usd.TimeCode(0))
    api.SetTranslate(Gf.Vec3d(*POSE_B["translate"]), Usd.TimeCode(10))
    api.SetRotate(Gf.Vec3f(*POSE_B["rotate"]), UsdGeom.XformCommonAPI.RotationOrderXYZ, Usd.TimeCode(10))
    pts = _voxel_centres(posed)
    n = np.random.default_rng(1).normal(size=(len(pts), 3))
    want = usdlightvol.evaluate(posed, pts, n)
    assert np.allclose(usdlightvol.evaluate(animated, pts, n, time=10), want, rtol=1e-9, atol=1e-12)
    assert not np.allclose(usdlightvol.evaluate(animated, pts, n, time=0), want, rtol=1e-3)
    with pytest.raises(usdlightvol.BakeError, match="time must be a finite number"):
        usdlightvol.evaluate(animated, pts, n, time=float("nan"))
