"""Point-light formulas (pointlights.py) where tests/runtime/test_pointlights.py left mutants alive: a spot
whose axis is not +-Z, points exactly on a spot's axis, and a sheared RectLight seen from behind
(docs/mutation.md)."""

import numpy as np
import pytest
from pxr import Gf, UsdGeom

from tests.runtime.test_pointlights import COLOR, make_light, pack
from usdlightvol import BakeError
from usdlightvol.lights.light import Shaping
from usdlightvol.runtime.pointlights import evaluate_lights


@pytest.mark.parametrize("softness", [0.5, 0.0])
def test_spot_with_a_tilted_axis_follows_usdlux(softness):
    prim = make_light("spot", translate=(0, 0, 0), rotate=(30.0, 40.0, 10.0), cone=30.0, softness=softness, radius=0.01)
    light = pack(prim)
    axis = np.asarray(light.direction, float)
    assert abs(axis[2]) < 0.95 and abs(axis[0]) > 0.1 and abs(axis[1]) > 0.1
    shaping = Shaping(axis=axis, cone_angle=30.0, softness=softness)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(3000, 3)) + 2.0 * axis
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    L0, _ = evaluate_lights([light], 5.0 * dirs)
    point = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0), radius=0.01))
    P0, _ = evaluate_lights([point], 5.0 * dirs)
    f = shaping.factor(dirs)
    assert (
        np.any(f[:, 0] == 0) and np.any(f[:, 0] == 1) and (softness == 0 or np.any((f[:, 0] > 0.05) & (f[:, 0] < 0.95)))
    )
    assert np.allclose(L0, P0 * f, rtol=1e-4, atol=1e-6 * P0.max())


def test_points_on_a_spots_axis_are_finite():
    prim = make_light(
        "spot", translate=(0.3, -0.2, 0.1), rotate=(35.26439, 45.0, 0.0), cone=30.0, softness=0.5, radius=0.05
    )
    light = pack(prim)
    axis = np.asarray(light.direction, float)
    t = np.geomspace(0.06, 50.0, 4000)
    pts = np.asarray(light.position)[None, :] + np.concatenate([t, -t])[:, None] * axis[None, :]
    for dtype in (np.float32, np.float64):
        L0, L1 = evaluate_lights([light], pts, dtype=dtype)
        assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
        assert np.all(L0[:4000] > 0) and np.all(L0[4000:] == 0)  # ahead lit, behind dark


def test_sheared_rect_is_one_sided():
    prim = make_light("rect", translate=(0, 0, 0), rotate=(0, 0, 0), width=2.0, height=1.0)
    UsdGeom.Xformable(prim).AddTransformOp(opSuffix="shear").Set(
        Gf.Matrix4d(1, 0, 0, 0, 0.6, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1)
    )
    light = pack(prim)
    u, v = np.asarray(light.axis_u), np.asarray(light.axis_v)
    assert abs(u @ v) > 1e-3  # the quad model, not the rect
    n = np.asarray(light.direction, float)
    rng = np.random.default_rng(1)
    side = rng.uniform(-3, 3, size=(500, 3))
    h = side @ n
    L0, L1 = evaluate_lights([light], side)
    assert np.all(L0[h < -1e-3] == 0) and np.all(L1[h < -1e-3] == 0)
    assert np.all(L0[h > 1e-3] > 0)


def _with(light, **changes):
    import dataclasses

    return dataclasses.replace(light, **changes)


def test_lights_of_one_kind_add_up():
    """Two tilted spots, two rects, two disks evaluated together equal the sums of each alone
    (per-light arrays: the normalisation of each light's axis is its own)."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(-4, 4, size=(800, 3))
    for kind in ("spot", "rect", "disk"):
        a = pack(make_light(kind, translate=(0.5, 1.0, 0.0), rotate=(30.0, 40.0, 10.0), width=3.0, height=1.5))
        b = pack(make_light(kind, translate=(-1.0, 0.0, 1.0), rotate=(-50.0, 10.0, 70.0), width=0.5, height=2.5))
        both0, both1 = evaluate_lights([a, b], pts, dtype=np.float64)
        a0, a1 = evaluate_lights([a], pts, dtype=np.float64)
        b0, b1 = evaluate_lights([b], pts, dtype=np.float64)
        assert np.allclose(both0, a0 + b0, rtol=1e-9, atol=1e-15) and np.allclose(both1, a1 + b1, rtol=1e-9, atol=1e-15)
        assert np.any(a0 > 0) and np.any(b0 > 0)


def test_short_range_and_white_lights_are_kept():
    base = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0), radius=0.01))
    for light in (_with(base, range=0.5), _with(base, colour=np.ones(3))):
        L0, _ = evaluate_lights([light], np.array([[0.1, 0.0, 0.0]]))
        assert np.all(L0 > 0)


def test_range_window_on_a_rect_light():
    """Beyond half the range the result is the unlimited one times smoothstep((4/3)(1 - d^2/R^2)),
    with d the distance to the light's centre."""
    far = pack(make_light("rect", translate=(0, 0, 0), rotate=(0, 0, 0), light_range=1e6))
    near = _with(far, range=4.0)
    n = np.asarray(far.direction, float)
    u = np.asarray(far.axis_u, float) / np.linalg.norm(far.axis_u)
    v = np.cross(n, u)
    d = np.linspace(2.1, 3.9, 40)
    pts = np.asarray(far.position) + d[:, None] * (0.8 * n + 0.5 * u + 0.33 * v) / np.linalg.norm([0.8, 0.5, 0.33])
    F0, _ = evaluate_lights([far], pts, dtype=np.float64)
    N0, _ = evaluate_lights([near], pts, dtype=np.float64)
    t = np.clip(4.0 / 3.0 * (1.0 - d**2 / 16.0), 0.0, 1.0)
    w = t * t * (3.0 - 2.0 * t)
    assert np.all(F0 > 0) and np.allclose(N0, F0 * w[:, None], rtol=1e-6)


def test_irradiance_is_l0_plus_l1_dot_n_for_many_points():
    from usdlightvol.runtime.pointlights import irradiance

    light = pack(make_light("disk"))
    rng = np.random.default_rng(3)
    pts = rng.uniform(-3, 3, size=(50, 3))
    nrm = rng.normal(size=(50, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    L0, L1 = evaluate_lights([light], pts, dtype=np.float64)
    got = irradiance([light], pts, nrm, dtype=np.float64)
    assert np.array_equal(got, L0 + np.einsum("ncj,nj->nc", L1, nrm))


def test_rect_on_its_axis_matches_the_form_factor():
    """On the axis of a W x H rect at height h: L1 . (toward it) = L F / 2 with the form factor
    F = (2/pi) [X' atan(Y / sqrt(1 + X^2)) + Y' atan(X / sqrt(1 + Y^2))], X = a/h, Y = b/h,
    X' = X / sqrt(1 + X^2), Y' = Y / sqrt(1 + Y^2) (half-sizes a, b)."""
    for w, hgt, h in [(3.0, 1.5, 1.3), (0.6, 2.2, 0.4)]:
        light = pack(make_light("rect", translate=(0, 0, 0), rotate=(20.0, -30.0, 5.0), width=w, height=hgt))
        n = np.asarray(light.direction, float)
        X, Y = (w / 2) / h, (hgt / 2) / h
        F = (2 / np.pi) * (
            X / np.sqrt(1 + X * X) * np.arctan(Y / np.sqrt(1 + X * X))
            + Y / np.sqrt(1 + Y * Y) * np.arctan(X / np.sqrt(1 + Y * Y))
        )
        _, L1 = evaluate_lights([light], (np.asarray(light.position) + h * n)[None], dtype=np.float64)
        assert np.allclose(L1[0] @ -n, np.asarray(light.colour) * F / 2, rtol=1e-6)


def _sheared(path, mirror):
    prim = make_light("rect", translate=(0.2, 0.1, -0.3), rotate=(20.0, 30.0, 0.0), width=2.0, height=1.0, path=path)
    xf = UsdGeom.Xformable(prim)
    xf.AddTransformOp(opSuffix="shear").Set(Gf.Matrix4d(1, 0, 0, 0, 0.6, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
    if mirror:  # a world mirror: the outermost op
        ops = xf.GetOrderedXformOps()
        flip = xf.AddScaleOp(opSuffix="mirror")
        flip.Set(Gf.Vec3f(-1, 1, 1))
        xf.SetXformOpOrder([flip] + ops)
    return pack(prim)


M = np.diag([-1.0, 1.0, 1.0])


def _mirror_field_check(a, b):
    """b is a mirrored by M: L0(M p) = L0(p) and L1(M p) = M L1(p)."""
    pts = np.random.default_rng(4).uniform(-3, 3, size=(400, 3))
    A0, A1 = evaluate_lights([a], pts, dtype=np.float64)
    B0, B1 = evaluate_lights([b], pts @ M, dtype=np.float64)
    assert np.any(A0 > 0)
    assert np.allclose(B0, A0, rtol=1e-6, atol=1e-12) and np.allclose(B1, A1 @ M, rtol=1e-6, atol=1e-12)


def test_a_mirrored_parallelogram_gives_the_mirrored_field():
    """The packed light mirrored by hand (its vertices then run clockwise about its normal)."""
    a = _sheared("/A", False)
    b = _with(
        a,
        position=np.asarray(a.position) @ M,
        direction=np.asarray(a.direction) @ M,
        axis_u=np.asarray(a.axis_u) @ M,
        axis_v=np.asarray(a.axis_v) @ M,
    )
    _mirror_field_check(a, b)


def test_a_mirrored_sheared_rect_light_prim_is_the_mirror_image():
    """A mirroring transform keeps a packed RectLight emitting along its local -Z (the packer
    reads lights through lights.read_light, which takes the handedness into account)."""
    _mirror_field_check(_sheared("/A", False), _sheared("/B", True))


# ---------------------------------------------------------------------------------------------
# Packing: the PackedLight numbers of each kind against the prim's authored values


def _f32(v):
    return np.asarray(v, np.float32).astype(np.float64)


def _axes(prim):
    from tests.runtime.test_pointlights import world

    m = world(prim)
    return m[0, :3], m[1, :3], m[2, :3], m[3, :3]


@pytest.mark.parametrize("softness", [0.3, 1.5, -0.5])
def test_a_spot_packs_its_cone_and_clipped_softness(softness):
    start = 1.0 - min(max(float(np.float32(softness)), 0.0), 1.0)  # the authored float, clipped
    prim = make_light("spot", translate=(0.1, 0.2, 0.3), cone=40.0, softness=softness, radius=0.5)
    x, y, z, t = _axes(prim)
    p = pack(prim)
    assert p.kind == "spot" and p.size == 0.5 and p.range == float(np.sqrt(np.float32(1e4 * 1e4)))
    assert p.cos_cone == float(np.float32(np.cos(np.radians(40.0))))
    assert p.cos_smooth == float(np.float32(np.cos(np.radians(40.0) * start)))
    assert np.array_equal(p.position, _f32(t)) and np.array_equal(p.colour, _f32(4.0 * np.array(COLOR)))
    assert np.allclose(p.direction, -z / np.linalg.norm(z), rtol=0, atol=1e-7)
    assert np.array_equal(p.axis_u, np.zeros(3)) and np.array_equal(p.axis_v, np.zeros(3))


def test_a_cone_of_180_degrees_or_more_is_a_point_light():
    for cone in (180.0, 200.0):
        p = pack(make_light("spot", cone=cone))
        assert p.kind == "point" and p.cos_cone == -1.0 and p.cos_smooth == -1.0


def test_rect_and_disk_pack_their_half_axes_and_equal_area_radius():
    rect = make_light("rect", width=2.0, height=1.0, light_range=None)
    x, y, z, t = _axes(rect)
    p = pack(rect)
    assert p.kind == "rect" and p.size == 0.0 and p.cos_cone == -1.0 and p.cos_smooth == -1.0
    assert np.allclose(p.axis_u, 1.0 * x, rtol=0, atol=1e-7) and np.allclose(p.axis_v, 0.5 * y, rtol=0, atol=1e-7)
    assert np.allclose(p.direction, -z, atol=1e-7) and np.array_equal(p.position, _f32(t))
    assert p.range == pytest.approx(np.sqrt(4.0 * 2.0 / (np.pi * 0.35)), rel=1e-6)  # max L A / (pi c)
    disk = make_light("disk", radius=0.5)
    UsdGeom.XformCommonAPI(disk).SetScale(Gf.Vec3f(2.0, 1.0, 1.0))  # an ellipse 1 x 0.5
    x, y, z, t = _axes(disk)
    p = pack(disk)
    assert p.kind == "disk" and p.size == pytest.approx(np.sqrt(1.0 * 0.5), rel=1e-7)
    assert np.allclose(p.axis_u, 0.5 * x, atol=1e-7) and np.allclose(p.axis_v, 0.5 * y, atol=1e-7)
    assert np.allclose(p.direction, -z / np.linalg.norm(z), atol=1e-7)


def test_shaping_on_a_rect_is_reported_and_not_packed(caplog):
    prim = make_light("rect")
    from pxr import UsdLux

    UsdLux.ShapingAPI.Apply(prim).CreateShapingConeAngleAttr(30.0)
    with caplog.at_level("WARNING", logger="usdlightvol"):
        p = pack(prim)
    assert "/Light" in caplog.text and "ShapingAPI" in caplog.text
    assert p.kind == "rect" and p.cos_cone == -1.0


def test_a_sphere_range_uses_its_projected_area():
    prim = make_light("spot", radius=0.25, light_range=None)
    p = pack(prim)
    assert p.range == pytest.approx(np.sqrt(4.0 * np.pi * 0.25**2 / (np.pi * 0.35)), rel=1e-6)


def test_a_treat_as_point_light_keeps_a_radius_below_one():
    from pxr import UsdLux

    prim = make_light("point", radius=0.5)
    UsdLux.SphereLight(prim).CreateTreatAsPointAttr(True)
    p = pack(prim)
    assert p.size == 0.5  # the authored radius, not the 1 cm fallback


def test_narrow_and_negative_cones(caplog):
    p = pack(make_light("spot", cone=0.5, softness=0.0))
    assert p.kind == "spot" and p.cos_cone == float(np.float32(np.cos(np.radians(0.5)))) == p.cos_smooth
    with pytest.raises(BakeError) as e:
        pack(make_light("spot", cone=-10.0, path="/Neg"))
    assert str(e.value).startswith("/Neg") and "cone" in str(e.value)


@pytest.mark.parametrize("focus, warned", [(0.0, False), (0.5, True)])
def test_focus_above_zero_is_reported(caplog, focus, warned):
    from pxr import UsdLux

    prim = make_light("spot")
    UsdLux.ShapingAPI(prim).CreateShapingFocusAttr(focus)
    with caplog.at_level("WARNING", logger="usdlightvol"):
        pack(prim)
    assert ("shaping:focus" in caplog.text) == warned


def test_a_zero_cone_packs_and_non_finite_shaping_is_named():
    p = pack(make_light("spot", cone=0.0))
    assert p.kind == "spot" and p.cos_cone == 1.0 and p.cos_smooth == 1.0
    for cone, softness, message in (
        (float("nan"), 0.3, "/Light: shaping:cone:angle is not finite (nan)"),
        (30.0, float("inf"), "/Light: shaping:cone:softness is not finite (inf)"),
    ):
        with pytest.raises(BakeError) as e:
            pack(make_light("spot", cone=cone, softness=softness))
        assert str(e.value) == message


def test_packing_keeps_the_path_and_the_shadow_fields():
    from usdlightvol.runtime.pointlights import PackedLight

    for kind in ("spot", "rect", "disk"):
        assert pack(make_light(kind, path="/Lamp")).path == "/Lamp"
    q = PackedLight(
        "point", np.zeros(3), np.ones(3), 2.0, size=0.1, path="/L", baked_shadows=True, shadow_slot=2
    ).quantised()
    assert q.path == "/L" and q.baked_shadows is True and q.shadow_slot == 2


def test_a_rect_with_an_open_cone_is_not_reported(caplog):
    from pxr import UsdLux

    prim = make_light("rect")
    UsdLux.ShapingAPI.Apply(prim).CreateShapingConeAngleAttr(180.0)
    with caplog.at_level("WARNING", logger="usdlightvol"):
        pack(prim)
    assert "ShapingAPI" not in caplog.text


def test_a_non_finite_authored_range_is_named():
    with pytest.raises(BakeError) as e:
        pack(make_light("point", light_range=float("inf")))
    assert str(e.value) == "/Light: pointLightVolume:range is not finite (inf)"


def test_authored_ranges_below_one_and_a_non_finite_cutoff():
    for r in (0.0, 0.5):
        assert pack(make_light("point", light_range=r)).range == float(np.sqrt(np.float32(r * r)))
    from pxr import Sdf

    from usdlightvol.usd import schema

    prim = make_light("point", light_range=None)
    prim.CreateAttribute(schema.PLV_CUTOFF, Sdf.ValueTypeNames.Float).Set(float("nan"))
    with pytest.raises(BakeError) as e:
        pack(prim)
    assert str(e.value) == f"/Light: {schema.PLV_CUTOFF} is not finite (nan)"


# ---------------------------------------------------------------------------------------------
# evaluate_lights' inputs and the per-light shadow factor


def _mixed_lights():
    """Lights of every model in one list, with a black and a range-0 light between them (those
    are skipped, so each model's lights are not the list's consecutive columns)."""
    from usdlightvol.runtime.pointlights import PackedLight

    base = PackedLight("point", np.array([0.3, -0.2, 0.1]), np.array([2.0, 1.0, 0.5]), 6.0, size=0.2)
    rect = pack(
        make_light(
            "rect",
            translate=(0.5, 1.0, 0.0),
            rotate=(30.0, 40.0, 10.0),
            width=1.5,
            height=1.0,
            light_range=8.0,
            path="/R",
        )
    )
    return [
        _with(base, colour=np.zeros(3)),  # black: skipped
        pack(make_light("spot", translate=(-1.0, 0.5, 0.2), rotate=(30.0, 40.0, 10.0), light_range=7.0, path="/S")),
        base,
        _with(base, range=0.0, position=np.array([1.0, 1.0, 1.0])),  # range 0: skipped
        rect,
        pack(make_light("disk", translate=(-0.5, -1.0, 0.5), rotate=(-50.0, 10.0, 70.0), light_range=6.0, path="/D")),
        _with(base, position=np.array([-2.0, 1.0, -1.0]), colour=np.array([0.5, 1.0, 2.0])),
    ]


def test_shadow_factors_scale_each_light_at_each_point():
    """shadow[:, j] multiplies light j's L0 and L1 point by point: the sum of the lights alone
    weighted by their columns, for more points than one chunk (Morton-ordered, two threads)."""
    lights = _mixed_lights()
    rng = np.random.default_rng(5)
    n = 8192 + 700
    pts = rng.uniform(-4, 4, size=(n, 3))
    f = rng.uniform(0.0, 1.0, size=(n, len(lights)))
    f[rng.uniform(size=f.shape) < 0.2] = 0.0
    want0, want1 = np.zeros((n, 3)), np.zeros((n, 3, 3))
    for j, light in enumerate(lights):
        a0, a1 = evaluate_lights([light], pts, dtype=np.float64, threads=1)
        want0 += f[:, j, None] * a0
        want1 += f[:, j, None, None] * a1
        assert j in (0, 3) or np.count_nonzero(a0[:, 0]) > 100
    for threads in (1, 2):
        got0, got1 = evaluate_lights(lights, pts, dtype=np.float64, shadow=f, threads=threads)
        assert np.allclose(got0, want0, rtol=1e-9, atol=1e-14) and np.allclose(got1, want1, rtol=1e-9, atol=1e-14)
    ones0, ones1 = evaluate_lights(lights, pts, dtype=np.float64, shadow=np.ones_like(f))
    none0, none1 = evaluate_lights(lights, pts, dtype=np.float64)
    assert np.allclose(ones0, none0, rtol=1e-12, atol=0) and np.allclose(ones1, none1, rtol=1e-12, atol=0)


def test_a_point_light_in_float32_against_its_closed_form():
    """A sphere light of radius s and radiance C at distance d (inside half its range):
    L0 = C s^2 / (2 d^2) (times the 1 + 1e-5 margin) and L1 = -L0 d_vec / d, in float32 too."""
    from usdlightvol.runtime.pointlights import PackedLight

    light = PackedLight("point", np.array([0.25, -0.5, 1.0]), np.array([3.0, 2.0, 1.0]), 40.0, size=0.3)
    rng = np.random.default_rng(6)
    dirs = rng.normal(size=(300, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d = rng.uniform(0.5, 19.0, size=300)
    pts = light.position + d[:, None] * dirs
    a0 = 0.5 * 0.3**2 / d**2
    for dtype, tol in ((np.float64, 1e-12), (np.float32, 2e-5)):
        L0, L1 = evaluate_lights([light], pts, dtype=dtype)
        assert np.allclose(L0, a0[:, None] * light.colour * (1 + 1e-5), rtol=tol, atol=0)
        want1 = -a0[:, None, None] * light.colour[None, :, None] * dirs[:, None, :]
        assert np.all(np.abs(L1 - want1) <= tol * a0[:, None, None])


def test_bad_points_and_shadows_are_named():
    lights = _mixed_lights()[:3]
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError) as e:
        evaluate_lights(lights, np.array([[0.0, np.nan, 0.0]]))
    assert str(e.value) == "evaluate_lights: points must be finite"
    for shadow, shape in ((np.ones((4, 2)), (4, 2)), (np.ones((3, 3)), (3, 3)), (np.ones(12), (12,))):
        with pytest.raises(ValueError) as e:
            evaluate_lights(lights, pts, shadow=shadow)
        assert str(e.value) == f"evaluate_lights: shadow must be finite with shape (4, 3), got {shape}"
    bad = np.ones((4, 3))
    bad[2, 1] = np.inf
    with pytest.raises(ValueError) as e:
        evaluate_lights(lights, pts, shadow=bad)
    assert str(e.value) == "evaluate_lights: shadow must be finite with shape (4, 3), got (4, 3)"


def test_no_points_or_no_lit_lights():
    lights = _mixed_lights()
    L0, L1 = evaluate_lights(lights, np.zeros((0, 3)))
    assert L0.shape == (0, 3) and L1.shape == (0, 3, 3)
    L0, L1 = evaluate_lights([lights[0], lights[3]], np.ones((5, 3)), shadow=np.ones((5, 2)))
    assert L0.shape == (5, 3) and L1.shape == (5, 3, 3) and not L0.any() and not L1.any()


def _lambert_polygon(corners, normal, colour, pts):
    """L1 (N, 3, 3) of a one-sided polygon of radiance colour by Lambert's formula, written
    out again: (1/2pi) int L w dw = (L/4pi) sum_i theta_i unit(v_i x v_(i+1)), v_i = corner_i - p,
    oriented toward the polygon; zero behind its emitting side."""
    v = corners[None, :, :] - pts[:, None, :]  # (N, K, 3)
    w = np.roll(v, -1, axis=1)
    c = np.cross(v, w)
    theta = np.arctan2(np.linalg.norm(c, axis=2), np.einsum("nkj,nkj->nk", v, w))
    vec = np.einsum("nk,nkj->nj", theta, c / np.linalg.norm(c, axis=2, keepdims=True)) / (4 * np.pi)
    toward = corners.mean(axis=0)[None] - pts
    vec *= np.sign(np.einsum("nj,nj->n", vec, toward))[:, None]
    lit = (pts - corners.mean(axis=0)) @ normal > 0
    return np.where(lit[:, None, None], np.asarray(colour)[None, :, None] * vec[:, None, :], 0.0)


def test_parallelograms_together_match_lambert():
    """Two sheared RectLights in one list (each one's 4th edge is its own) against Lambert's
    polygon formula, L1 and L0 = |L1| (x 1 + 1e-5); to 1e-6, as the packed normal is float32
    and so not exactly normal to the packed axes."""
    a = _sheared("/A", False)
    b = _with(
        _sheared("/B", False),
        position=np.array([-1.5, 0.7, 1.2]),
        colour=np.array([0.5, 2.0, 1.0]),
        axis_u=np.array([0.3, 0.8, -0.2]),
        axis_v=np.array([0.9, -0.1, 0.4]),
    )
    b = _with(b, direction=np.cross(b.axis_u, b.axis_v) / np.linalg.norm(np.cross(b.axis_u, b.axis_v)))
    pts = np.random.default_rng(7).uniform(-4, 4, size=(600, 3))
    want, want0 = np.zeros((600, 3, 3)), np.zeros((600, 3))
    for lt in (a, b):
        u, v = np.asarray(lt.axis_u), np.asarray(lt.axis_v)
        assert abs(u @ v) > 1e-3
        corners = np.asarray(lt.position) + np.stack([-u - v, u - v, u + v, -u + v])
        one = _lambert_polygon(corners, np.asarray(lt.direction), lt.colour, pts)
        want, want0 = want + one, want0 + np.linalg.norm(one, axis=2) * (1 + 1e-5)
    L0, L1 = evaluate_lights([a, b], pts, dtype=np.float64)
    assert np.count_nonzero(L0[:, 0]) > 300
    assert np.allclose(L1, want, rtol=1e-6, atol=1e-7)
    assert np.allclose(L0, want0, rtol=1e-6, atol=1e-7)


def _point_closed_form(lights, pts):
    """L0 (N, 3) of small sphere lights outside their radius and within half their range:
    sum C s^2 / (2 d^2) x (1 + 1e-5)."""
    pos = np.array([lt.position for lt in lights])
    d2 = ((pts[:, None, :] - pos[None]) ** 2).sum(axis=2)
    s2 = np.array([lt.size for lt in lights]) ** 2
    col = np.array([lt.colour for lt in lights])
    return (0.5 * s2[None] / d2) @ col * (1 + 1e-5)


def test_a_light_out_of_range_does_not_hide_the_next_model():
    """A point light whose range misses every point comes first in the model order; the disk
    after it still lights its axis: L1 . (-n) = L0 / (1 + 1e-5) = C F / 2, F = R^2 / (h^2 + R^2)."""
    from usdlightvol.runtime.pointlights import PackedLight

    far = PackedLight("point", np.array([50.0, 0.0, 0.0]), np.ones(3), 1.0, size=0.1)
    disk = pack(make_light("disk", translate=(0.2, -0.1, 0.3), rotate=(20.0, -30.0, 5.0), radius=0.7, path="/D"))
    n = np.asarray(disk.direction, float)
    h = np.linspace(0.3, 3.0, 10)
    pts = np.asarray(disk.position) + h[:, None] * n
    F = disk.size**2 / (h**2 + disk.size**2)
    want = F[:, None] * np.asarray(disk.colour) / 2
    L0, L1 = evaluate_lights([far, disk], pts, dtype=np.float64)
    assert np.allclose(L1 @ -n, want, rtol=1e-6) and np.allclose(L0, want * (1 + 1e-5), rtol=1e-6)


def test_more_lights_in_range_than_the_pair_budget():
    """40000 point lights around a few points (more than the 2^15 light x point pairs of a block
    for one point): the sum of their closed forms."""
    from usdlightvol.runtime.pointlights import PackedLight

    rng = np.random.default_rng(8)
    dirs = rng.normal(size=(40000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cols = rng.uniform(0.0, 1.0, size=(40000, 3)) + 0.01
    lights = [PackedLight("point", 3.0 * d, c, 100.0, size=0.05) for d, c in zip(dirs, cols)]
    pts = rng.uniform(-0.5, 0.5, size=(5, 3))
    L0, _ = evaluate_lights(lights, pts, dtype=np.float64)
    assert np.allclose(L0, _point_closed_form(lights, pts), rtol=1e-9)


def test_blocks_after_one_with_no_light_in_range():
    """600 short-range point lights at one end of a row of points: with that many lights a
    chunk is evaluated in blocks of 64 points, and the first blocks meet none of them.  Against
    the closed form times the range window smoothstep((4/3)(1 - d^2/R^2))."""
    from usdlightvol.runtime.pointlights import PackedLight

    rng = np.random.default_rng(9)
    pos = np.column_stack([rng.uniform(9.0, 10.0, 600), np.full(600, 0.2), rng.uniform(-0.1, 0.1, 600)])
    lights = [PackedLight("point", q, np.array([1.0, 0.5, 0.25]), 0.8, size=0.01) for q in pos]
    pts = np.column_stack([np.linspace(0.0, 10.0, 300), np.zeros(300), np.zeros(300)])
    d2 = ((pts[:, None, :] - pos[None]) ** 2).sum(axis=2)
    t = np.clip(4.0 / 3.0 * (1.0 - d2 / 0.8**2), 0.0, 1.0)
    want = (0.5 * 0.01**2 / d2 * t * t * (3.0 - 2.0 * t)).sum(axis=1)[:, None] * np.array([1.0, 0.5, 0.25])
    L0, _ = evaluate_lights(lights, pts, dtype=np.float64)
    assert np.count_nonzero(want[:, 0]) > 20 and np.all(want[:100] == 0)
    assert np.allclose(L0, want * (1 + 1e-5), rtol=1e-9, atol=1e-15)


def test_range_window_of_a_range_below_one():
    """One point light of range 0.6 seen from between half its range and its range: the closed
    form times smoothstep((4/3)(1 - d^2/R^2))."""
    from usdlightvol.runtime.pointlights import PackedLight

    light = PackedLight("point", np.array([0.5, -0.25, 0.125]), np.array([1.0, 2.0, 3.0]), 0.6, size=0.02)
    d = np.linspace(0.31, 0.59, 15)
    pts = light.position + d[:, None] * np.array([0.6, 0.0, 0.8])
    t = np.clip(4.0 / 3.0 * (1.0 - d**2 / 0.36), 0.0, 1.0)
    want = _point_closed_form([light], pts) * (t * t * (3.0 - 2.0 * t))[:, None]
    L0, _ = evaluate_lights([light], pts, dtype=np.float64)
    assert np.all(t < 1) and np.allclose(L0, want, rtol=1e-9, atol=0)
