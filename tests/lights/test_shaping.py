"""UsdLux ShapingAPI (focus, focusTint, cone angle and softness) against the formulas written out in
usdLux/schema.usda, at many angles: Shaping.factor, what read_scene builds from a prim, and the
baked SH of a spot (a point light, so the bake is exact, and a small sphere light)."""

import numpy as np
import pytest
from pxr import Gf, UsdLux

from tests.support.scenes import new_stage, place, probe_sh
from usdlightvol.lights.light import Shaping
from usdlightvol.scene.scene import read_scene


def _smoothstep(x, a, b):
    if x <= a:
        return 0.0
    if x >= b:
        return 1.0
    t = (x - a) / (b - a)
    return t * t * (3.0 - 2.0 * t)


def spec_factor(theta, cone=90.0, softness=0.0, focus=0.0, tint=(0.0, 0.0, 0.0)):
    """RGB multiplier for emission at angle theta (radians) off the light's axis, per the spec:
    focusFactor = |cos theta|^focus (focus < 0 ignored), colour = lerp(focusFactor, tint, white);
    0 beyond the cone, else times 1 - smoothstep(theta, lerp(softness, cutoff, 0), cutoff)."""
    f = abs(np.cos(theta)) ** focus if focus > 0 else 1.0
    colour = np.asarray(tint, float) + f * (1.0 - np.asarray(tint, float))
    cutoff = np.radians(cone)
    if theta > cutoff:
        return np.zeros(3)
    start = cutoff + min(max(softness, 0.0), 1.0) * (0.0 - cutoff)
    return colour * (1.0 - _smoothstep(theta, start, cutoff))


CASES = [
    dict(cone=30.0, softness=0.5),
    dict(cone=45.0, softness=1.0),
    dict(cone=60.0, softness=0.0),
    dict(cone=40.0, softness=1.7),  # clamped to 1
    dict(cone=50.0, softness=-0.4),  # clamped to 0
    dict(cone=180.0, focus=3.0),  # focus emits behind too (|cos|)
    dict(cone=180.0, focus=2.0, tint=(0.2, 0.5, 1.0)),
    dict(cone=70.0, softness=0.3, focus=1.5, tint=(0.9, 0.1, 0.0)),
    dict(cone=90.0, focus=-2.0),  # negative focus ignored
    dict(cone=120.0, softness=0.25, focus=0.5, tint=(1.0, 1.0, 1.0)),  # white tint disables focus
]
ANGLES = np.radians(np.arange(0.0, 180.0, 2.5) + 0.7)


@pytest.mark.parametrize("case", CASES)
def test_factor_follows_the_usdlux_formulas(case):
    axis = np.array([0.3, -0.8, 0.52])
    axis /= np.linalg.norm(axis)
    helper = np.cross(axis, [1.0, 0.0, 0.0])
    helper /= np.linalg.norm(helper)
    dirs = np.cos(ANGLES)[:, None] * axis + np.sin(ANGLES)[:, None] * helper
    s = Shaping(
        axis=axis,
        focus=case.get("focus", 0.0),
        focus_tint=np.array(case.get("tint", (0.0, 0.0, 0.0))),
        cone_angle=case["cone"],
        softness=case.get("softness", 0.0),
    )
    expect = np.array([spec_factor(t, **case) for t in ANGLES])
    assert np.allclose(s.factor(dirs), expect, rtol=1e-9, atol=1e-12)
    assert np.any(expect > 0) and (case["cone"] >= 180 or np.any(expect == 0))


def _spot(st, case, path="/Spot", radius=0.1, treat_as_point=True):
    """A sphere light at (0, 3, 0) aimed down -Y (rotateX -90 turns its -Z axis to -Y)."""
    s = place(UsdLux.SphereLight.Define(st, path), translate=(0, 3, 0), rotate=(-90, 0, 0))
    s.CreateRadiusAttr(radius)
    s.CreateIntensityAttr(100.0)
    s.CreateTreatAsPointAttr(treat_as_point)
    sh = UsdLux.ShapingAPI.Apply(s.GetPrim())
    sh.CreateShapingConeAngleAttr(case["cone"])
    if "softness" in case:
        sh.CreateShapingConeSoftnessAttr(case["softness"])
    if "focus" in case:
        sh.CreateShapingFocusAttr(case["focus"])
    if "tint" in case:
        sh.CreateShapingFocusTintAttr(Gf.Vec3f(*case["tint"]))
    return s


def test_read_scene_takes_every_shaping_input_and_the_world_axis():
    st = new_stage()
    case = dict(cone=70.0, softness=0.3, focus=1.5, tint=(0.9, 0.1, 0.0))
    _spot(st, case)
    (light,) = read_scene(st).lights
    s = light.shaping
    assert (s.cone_angle, s.softness, s.focus) == pytest.approx((70.0, 0.3, 1.5))
    assert np.allclose(s.focus_tint, case["tint"]) and np.allclose(s.axis, [0, -1, 0], atol=1e-12)


def test_shaping_fallbacks_are_the_specs():
    st = new_stage()
    s = place(UsdLux.SphereLight.Define(st, "/S"), translate=(0, 0, 0), rotate=(0, 0, 0))
    UsdLux.ShapingAPI.Apply(s.GetPrim())
    (light,) = read_scene(st).lights
    sh = light.shaping
    assert (sh.cone_angle, sh.softness, sh.focus) == (90.0, 0.0, 0.0) and np.all(sh.focus_tint == 0.0)


# probes on a circle of radius 3 about the light, in the x-y plane, at these angles off its -Y axis
PROBE_DEGREES = np.array([0.0, 7.0, 15.0, 21.0, 26.0, 29.0, 33.0, 50.0, 80.0, 100.0, 150.0])


@pytest.mark.parametrize("case", [CASES[0], CASES[6], CASES[7]])
def test_baked_spot_follows_the_formulas_at_every_angle(case):
    st = new_stage()
    _spot(st, case)
    a = np.radians(PROBE_DEGREES)
    pts = np.column_stack([3.0 * np.sin(a), 3.0 - 3.0 * np.cos(a), np.zeros_like(a)])
    L0, L1, _ = probe_sh(st, pts, samples=16)
    E = 100.0 * np.pi * 0.1**2 / 9.0  # unnormalised point: I = L pi r^2, E = I / d^2
    f = np.array([spec_factor(t, **case) for t in a])
    to_light = np.column_stack([-np.sin(a), np.cos(a), np.zeros_like(a)])
    assert np.allclose(L0, E * f / (4 * np.pi), rtol=1e-6, atol=1e-12)
    assert np.allclose(L1, E * f[:, :, None] * to_light[:, None, :] / (2 * np.pi), rtol=1e-6, atol=1e-12)


def test_baked_small_sphere_spot_follows_the_formulas():
    case = CASES[7]
    st = new_stage()
    _spot(st, case, radius=0.01, treat_as_point=False)
    a = np.radians(PROBE_DEGREES)
    pts = np.column_stack([3.0 * np.sin(a), 3.0 - 3.0 * np.cos(a), np.zeros_like(a)])
    L0, _, _ = probe_sh(st, pts, samples=256)
    sin_t = 0.01 / 3.0
    l0 = 100.0 * (1.0 - np.sqrt(1.0 - sin_t**2)) / 2.0  # sphere of radiance 100, unshaped
    f = np.array([spec_factor(t, **case) for t in a])
    assert np.allclose(L0, l0 * f, rtol=2e-3, atol=1e-12 * l0)
