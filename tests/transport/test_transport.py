"""Light transport against analytic answers (independent formulas, not earlier output)."""

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdLux

from tests.support.scenes import cube, material, new_stage, place, probe_sh, quad, volume
from usdlightvol import sh

UP = np.array([0.0, 1.0, 0.0])


@pytest.mark.parametrize("albedo", [0.5, 0.9])
def test_furnace_enclosure(albedo):
    """Closed emissive box: radiance is Le / (1 - a) everywhere inside, L1 = 0."""
    st = new_stage()
    cube(st, "/Box", size=2.0, inward=True, mat=material(st, "/M", (albedo,) * 3, (1.0, 1.0, 1.0)))
    pts = np.array([[0, 0, 0], [0.5, -0.3, 0.2], [-0.8, 0.8, -0.8], [0.9, 0, 0]])
    # per-sample noise grows with path length ~ 1/(1-a); 16k samples keep 3 sigma under 2%
    L0, L1, _ = probe_sh(st, pts, samples=4096 if albedo < 0.8 else 16384)
    expected = 1.0 / (1.0 - albedo)
    assert np.allclose(L0, expected, rtol=0.02), L0
    assert np.abs(L1).max() < 0.03 * expected


def test_sphere_light_unoccluded():
    st = new_stage()
    light = place(UsdLux.SphereLight.Define(st, "/L"), translate=(0.3, 2.0, -1.0))
    light.CreateRadiusAttr(0.4)
    light.CreateIntensityAttr(10.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
    pts = np.array([[0, 0, 0], [1.0, -1.0, 0.5]])
    L0, L1, _ = probe_sh(st, pts, samples=1024)
    for p, l0, l1 in zip(pts, L0, L1):
        to = np.array([0.3, 2.0, -1.0]) - p
        d = np.linalg.norm(to)
        t = np.arcsin(0.4 / d)
        for c, col in enumerate((1.0, 0.5, 0.25)):
            L = 10.0 * col
            assert l0[c] == pytest.approx(L * (1 - np.cos(t)) / 2, rel=0.02)
            assert l1[c] == pytest.approx(L * np.sin(t) ** 2 / 2 * to / d, rel=0.02, abs=1e-4 * L)
        # facing the light, L0 + L1.n under-reads the exact E/pi = L sin^2 t (the L1 model)
        assert sh.evaluate(l0, l1, to / d)[0] <= 10.0 * np.sin(t) ** 2 * 1.0001


def test_sky_over_ground():
    """Dome radiance 1 over a (nearly infinite) ground of albedo a: L0 = (1+a)/2, L1 = (1-a)/2 up."""
    a = 0.5
    st = new_stage()
    quad(st, "/Ground", (0, 0, 0), 1000.0, normal_axis=1, up=True, mat=material(st, "/G", (a,) * 3))
    UsdLux.DomeLight.Define(st, "/Sky").CreateIntensityAttr(1.0)
    L0, L1, _ = probe_sh(st, [[0, 1, 0], [3, 0.2, -2]], samples=8192)
    assert np.allclose(L0, (1 + a) / 2, rtol=0.02)
    assert np.allclose(L1[:, :, 1], (1 - a) / 2, rtol=0.03)
    assert np.abs(L1[:, :, [0, 2]]).max() < 0.01


def _rect(st, path="/Rect", y=2.0, size=1.0, L=5.0):
    light = place(UsdLux.RectLight.Define(st, path), translate=(0, y, 0), rotate=(-90, 0, 0))  # emits -Y
    light.CreateWidthAttr(size)
    light.CreateHeightAttr(size)
    light.CreateIntensityAttr(L)
    return light


def _rect_solid_angle(a, b, d):
    return 4 * np.arcsin(a * b / np.sqrt((a * a + 4 * d * d) * (b * b + 4 * d * d)))


def test_rect_light_solid_angle_and_irradiance():
    st = new_stage()
    _rect(st, y=2.0, size=1.0, L=5.0)
    L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=8192)
    assert L0[0, 0] == pytest.approx(5.0 * _rect_solid_angle(1, 1, 2) / (4 * np.pi), rel=0.02)
    # exact irradiance by midpoint quadrature over the rectangle: E = L int cos cos' / r^2 dA
    g = (np.arange(400) + 0.5) / 400 - 0.5
    x, z = np.meshgrid(g, g)
    r2 = x * x + z * z + 4.0
    E = 5.0 * np.sum((2 / np.sqrt(r2)) ** 2 / r2) / 400**2
    assert L1[0, 0, 1] == pytest.approx(E / (2 * np.pi), rel=0.02)


def test_shadowing_occluder_hides_half_the_light():
    """A black half-plane under the light's centre line hides exactly half of it."""
    open_stage = new_stage()
    _rect(open_stage)
    st = new_stage()
    _rect(st)
    black = material(st, "/Black", (0.0, 0.0, 0.0))
    quad(st, "/Occluder", (50.0, 1.0, 0.0), 50.0, normal_axis=1, up=True, mat=black)  # covers x > 0
    L0o, _, _ = probe_sh(open_stage, [[0, 0, 0]], samples=8192)
    L0s, L1s, _ = probe_sh(st, [[0, 0, 0]], samples=8192)
    assert L0s[0, 0] == pytest.approx(0.5 * L0o[0, 0], rel=0.02)
    assert L1s[0, 0, 0] < 0  # light now comes from -x


def test_fully_shadowed_probe_is_dark():
    st = new_stage()
    _rect(st)
    quad(st, "/Roof", (0, 1.0, 0), 20.0, normal_axis=1, up=True, mat=material(st, "/K", (0, 0, 0)))
    L0, _, _ = probe_sh(st, [[0, 0, 0]], samples=512)
    assert np.abs(L0).max() < 1e-9


def test_disk_light_on_axis():
    st = new_stage()
    d = place(UsdLux.DiskLight.Define(st, "/D"), translate=(0, 1.5, 0), rotate=(-90, 0, 0))
    d.CreateRadiusAttr(0.5)
    d.CreateIntensityAttr(2.0)
    L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=8192)
    r, h = 0.5, 1.5
    omega = 2 * np.pi * (1 - h / np.hypot(h, r))
    E = np.pi * 2.0 * r * r / (h * h + r * r)
    assert L0[0, 0] == pytest.approx(2.0 * omega / (4 * np.pi), rel=0.02)
    assert L1[0, 0, 1] == pytest.approx(E / (2 * np.pi), rel=0.02)


def test_distant_light_delta_and_normalized():
    for angle, normalize in ((0.0, False), (0.53, True), (40.0, True)):
        st = new_stage()
        dl = place(UsdLux.DistantLight.Define(st, "/Sun"), rotate=(-90, 0, 0))  # travels -Y: from +Y
        dl.CreateIntensityAttr(3.0)
        dl.CreateAngleAttr(angle)
        dl.CreateNormalizeAttr(normalize)
        L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=2048)
        # irradiance facing the light is the intensity (lux) in both cases
        half = np.radians(angle) / 2
        solid = 2 * np.pi * (1 - np.cos(half))
        L = 3.0 / (np.pi * np.sin(half) ** 2) if angle else None
        expect_L0 = 3.0 / (4 * np.pi) if not angle else L * solid / (4 * np.pi)
        assert L0[0, 0] == pytest.approx(expect_L0, rel=0.01)
        assert L1[0, 0, 1] > 0 and abs(L1[0, 0, 0]) < 0.02 * L1[0, 0, 1]
        # irradiance facing the light is the intensity (lux): L1 = (1/2pi) int L cos dw = E / 2pi
        assert L1[0, 0, 1] == pytest.approx(3.0 / (2 * np.pi), rel=0.01)


def test_point_light_far_field():
    st = new_stage()
    s = place(UsdLux.SphereLight.Define(st, "/P"), translate=(0, 3, 0))
    s.CreateRadiusAttr(0.1)
    s.CreateTreatAsPointAttr(True)
    s.CreateIntensityAttr(100.0)
    L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=16)
    E = 100.0 * np.pi * 0.01 / 9.0
    assert L0[0, 0] == pytest.approx(E / (4 * np.pi), rel=1e-6)
    assert L1[0, 0, 1] == pytest.approx(E / (2 * np.pi), rel=1e-6)


# ShapingAPI cone, softness, focus and focusTint: tests/lights/test_shaping.py


def test_emissive_quad_seen_directly():
    st = new_stage()
    quad(st, "/Glow", (0, 2, 0), 0.5, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (4.0, 4.0, 4.0)))
    L0, _, _ = probe_sh(st, [[0, 0, 0]], samples=32768)
    assert L0[0, 0] == pytest.approx(4.0 * _rect_solid_angle(1, 1, 2) / (4 * np.pi), rel=0.03)


def test_light_link_excludes_receiver():
    st = new_stage()
    light = _rect(st)
    coll = UsdLux.LightAPI(light).GetLightLinkCollectionAPI()
    coll.CreateIncludeRootAttr(False)
    coll.CreateIncludesRel().AddTarget(Sdf.Path("/Other"))
    volume(st, "/Other")  # a receiver that exists (lights linking to nothing are culled)
    L0, _, _ = probe_sh(st, [[0, 0, 0]], samples=64, receiver="/probe")
    assert np.abs(L0).max() == 0.0
    L0, _, _ = probe_sh(st, [[0, 0, 0]], samples=64, receiver="/Other")
    assert L0[0, 0] > 0


def test_deterministic_for_a_seed():
    st = new_stage()
    cube(st, "/Box", size=2.0, inward=True, mat=material(st, "/M", (0.7,) * 3, (1, 1, 1)))
    a = probe_sh(st, [[0, 0, 0], [0.2, 0.1, 0]], samples=256, seed=7)[0]
    b = probe_sh(st, [[0, 0, 0], [0.2, 0.1, 0]], samples=256, seed=7)[0]
    c = probe_sh(st, [[0, 0, 0], [0.2, 0.1, 0]], samples=256, seed=8)[0]
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_probes_clearly_inside_geometry_are_not_traced():
    st = new_stage()
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    cube(st, "/Solid", centre=(1.0, 0, 0), size=1.0)
    L0, _, res = probe_sh(st, [[1.0, 0, 0], [1.2, 0.1, -0.1], [-1.0, 0, 0]], samples=256)
    assert list(res.samples) == [0, 0, 256]
    assert res.backface[0] == 1.0 and res.backface[2] == 0.0
    assert L0[2, 0] > 1.0 and np.all(L0[:2] == 0)  # traced; the skipped ones are left to the fill


def test_dome_light_link_applies_to_bounces():
    """Sky linked only to the probe: the ground it would light stays dark, so L0 = 1/2."""
    st = new_stage()
    quad(st, "/Ground", (0, 0, 0), 1000.0, normal_axis=1, up=True, mat=material(st, "/G", (0.5,) * 3))
    sky = UsdLux.DomeLight.Define(st, "/Sky")
    coll = UsdLux.LightAPI(sky).GetLightLinkCollectionAPI()
    coll.CreateIncludeRootAttr(False)
    coll.CreateIncludesRel().AddTarget(Sdf.Path("/V"))
    volume(st, "/V")
    L0, _, _ = probe_sh(st, [[0, 1, 0]], samples=2048, receiver="/V")
    assert L0[0, 0] == pytest.approx(0.5, rel=0.02)
