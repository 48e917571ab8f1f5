"""Point Light Volumes: packing UsdLux lights, the runtime L1 model against numerically
integrated physics, robustness (non-negative, finite, continuous), authoring round trip, speed."""

import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

from tests.support.scenes import new_stage, place
from usdlightvol import BakeError
from usdlightvol.lights.light import Shaping
from usdlightvol.runtime.pointlights import (
    DEFAULT_CUTOFF,
    PackedLight,
    author,
    evaluate_lights,
    irradiance,
    pack_stage,
    read_authored,
    read_light,
)
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import gf_to_numpy

COLOR = (1.0, 0.5, 0.25)
_ALIVE = []  # in-memory stages must outlive the prims the tests hold


# ---------------------------------------------------------------------------------------------
# Building lights


def make_light(
    kind,
    translate=(1.0, 2.0, -0.5),
    rotate=(30.0, 40.0, 10.0),
    intensity=4.0,
    radius=0.5,
    width=2.0,
    height=1.0,
    cone=40.0,
    softness=0.3,
    normalize=False,
    light_range=1e4,
    stage=None,
    path="/Light",
):
    """A light prim with PointLightVolumeAPI (authored range unless light_range is None)."""
    st = stage or new_stage()
    _ALIVE.append(st)
    if kind in ("point", "spot"):
        light = UsdLux.SphereLight.Define(st, path)
        light.CreateRadiusAttr(radius)
        if kind == "spot":
            shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
            shaping.CreateShapingConeAngleAttr(cone)
            shaping.CreateShapingConeSoftnessAttr(softness)
    elif kind == "rect":
        light = UsdLux.RectLight.Define(st, path)
        light.CreateWidthAttr(width)
        light.CreateHeightAttr(height)
    else:
        light = UsdLux.DiskLight.Define(st, path)
        light.CreateRadiusAttr(radius)
    light.CreateIntensityAttr(intensity)
    light.CreateColorAttr(Gf.Vec3f(*COLOR))
    light.CreateNormalizeAttr(normalize)
    place(light, translate, rotate)
    prim = light.GetPrim()
    prim.AddAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    if light_range is not None:
        prim.CreateAttribute(schema.PLV_RANGE, Sdf.ValueTypeNames.Float).Set(light_range)
    return prim


def pack(prim) -> PackedLight:
    return read_light(prim, UsdGeom.XformCache(), Usd.TimeCode.Default())


def world(prim) -> np.ndarray:
    return gf_to_numpy(UsdGeom.XformCache().GetLocalToWorldTransform(prim))


def _unit(v):
    return v / np.linalg.norm(v)


def _frame(axis):
    axis = _unit(np.asarray(axis, float))
    t = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    t = _unit(t)
    return t, np.cross(axis, t)


# ---------------------------------------------------------------------------------------------
# Physics by quadrature over the emitter: E = int L cos_r cos_e / r^2 dA (then / pi)


def _quadrature(q, n_e, dA, L, p, n, shaping=None):
    """E/pi at p (normal n) from emitter points q (K, 3) with normals n_e and areas dA."""
    v = q - p
    r2 = np.einsum("kj,kj->k", v, v)
    r = np.sqrt(r2)
    w = v / r[:, None]
    cos_r = np.maximum(w @ n, 0.0)
    cos_e = np.maximum(-np.einsum("kj,kj->k", w, n_e), 0.0)
    g = cos_r * cos_e / r2 * dA
    if shaping is None:
        return L * g.sum() / np.pi
    return (L[None, :] * shaping.factor(-w) * g[:, None]).sum(axis=0) / np.pi


def true_sphere(prim, p, n, shaping=None, steps=240):
    """Visible cap of the sphere only (cos_e > 0), midpoint rule in angles about the receiver."""
    m = world(prim)
    c, s = m[3, :3], float(UsdLux.SphereLight(prim).GetRadiusAttr().Get())
    L = float(UsdLux.LightAPI(prim).GetIntensityAttr().Get()) * np.array(COLOR)
    dist = np.linalg.norm(p - c)
    axis = (p - c) / dist
    t1, t2 = _frame(axis)
    tmax = np.arccos(s / dist)
    th = (np.arange(steps) + 0.5) / steps * tmax
    ph = (np.arange(2 * steps) + 0.5) / (2 * steps) * 2 * np.pi
    T, P = [a.ravel() for a in np.meshgrid(th, ph)]
    normal = np.cos(T)[:, None] * axis + np.sin(T)[:, None] * (np.cos(P)[:, None] * t1 + np.sin(P)[:, None] * t2)
    dA = s * s * np.sin(T) * (tmax / steps) * (np.pi / steps)
    return _quadrature(c + s * normal, normal, dA, L, p, n, shaping)


def _emitter(prim, steps):
    """Midpoint-rule points (K, 3), unit emitting normal and areas of a RectLight / DiskLight."""
    m = world(prim)
    if prim.IsA(UsdLux.RectLight):
        w, h = UsdLux.RectLight(prim).GetWidthAttr().Get(), UsdLux.RectLight(prim).GetHeightAttr().Get()
        x = ((np.arange(steps) + 0.5) / steps - 0.5) * w
        y = ((np.arange(steps) + 0.5) / steps - 0.5) * h
        X, Y = [a.ravel() for a in np.meshgrid(x, y)]
        dA_local = np.full(X.shape, w * h / steps**2)
    else:
        r = UsdLux.DiskLight(prim).GetRadiusAttr().Get()
        rr = (np.arange(steps) + 0.5) / steps * r
        ph = (np.arange(steps) + 0.5) / steps * 2 * np.pi
        R, P = [a.ravel() for a in np.meshgrid(rr, ph)]
        X, Y = R * np.cos(P), R * np.sin(P)
        dA_local = R * (r / steps) * (2 * np.pi / steps)
    local = np.stack([X, Y, np.zeros_like(X), np.ones_like(X)], axis=1)
    q = (local @ m)[:, :3]
    scale = np.linalg.norm(np.cross(m[0, :3], m[1, :3]))
    n_e = np.broadcast_to(_unit(-np.cross(m[0, :3], m[1, :3])), q.shape)  # emits along local -Z
    return q, n_e, dA_local * scale


def true_planar(prim, p, n, steps=300):
    """E/pi of a RectLight or DiskLight by quadrature over the emitter."""
    L = float(UsdLux.LightAPI(prim).GetIntensityAttr().Get()) * np.array(COLOR)
    return _quadrature(*_emitter(prim, steps), L, p, n)


def true_l1_planar(prim, p, steps=600):
    """(1/2pi) int L w dw of channel 0 (the exact SH L1) by quadrature over the emitter."""
    q, n_e, dA = _emitter(prim, steps)
    L = float(UsdLux.LightAPI(prim).GetIntensityAttr().Get()) * COLOR[0]
    v = q - p
    r2 = np.einsum("kj,kj->k", v, v)
    w = v / np.sqrt(r2)[:, None]
    dw = np.maximum(-np.einsum("kj,kj->k", w, n_e), 0.0) * dA / r2
    return L * (w * dw[:, None]).sum(axis=0) / (2 * np.pi)


def model(light: PackedLight, p, n, **kw):
    return irradiance([light], np.atleast_2d(p), np.atleast_2d(n), **kw)[0]


# ---------------------------------------------------------------------------------------------
# Facing the light: the model against physics


@pytest.mark.parametrize("kind", ["point", "spot", "rect", "disk"])
@pytest.mark.parametrize("radii", [10.0, 25.0])
def test_facing_the_light_matches_integrated_physics(kind, radii):
    prim = make_light(kind)
    light = pack(prim)
    m = world(prim)
    c = m[3, :3]
    axis = _unit(-m[2, :3])  # emission axis (local -Z)
    size = 0.5 if kind in ("point", "spot", "disk") else np.hypot(1.0, 0.5)
    t1, t2 = _frame(axis)
    # on the axis, and off it (inside the spot's full-intensity core; 50 deg for rect/disk)
    off = np.radians(15.0 if kind == "spot" else 50.0)
    for direction in (axis, np.cos(off) * axis + np.sin(off) * t1, np.cos(off) * axis - np.sin(off) * t2):
        p = c + radii * size * direction
        n = _unit(c - p)
        got = model(light, p, n)
        if kind in ("point", "spot"):
            shaping = Shaping(axis=axis, cone_angle=40.0, softness=0.3) if kind == "spot" else None
            expect = true_sphere(prim, p, n, shaping)
        else:
            expect = true_planar(prim, p, n)
        assert np.allclose(got, expect, rtol=0.02, atol=0), (kind, radii, got, expect)


def test_normalize_and_exposure_scale_like_usdlux():
    for kind in ("point", "rect", "disk"):
        plain = pack(make_light(kind))
        prim = make_light(kind, normalize=True)
        UsdLux.LightAPI(prim).CreateExposureAttr(1.0)
        area = {"point": 4 * np.pi * 0.25, "rect": 2.0, "disk": np.pi * 0.25}[kind]
        assert np.allclose(pack(prim).colour, plain.colour * 2.0 / area, rtol=1e-6)


def test_sheared_rect_matches_physics():
    st = new_stage()
    xf = UsdGeom.Xform.Define(st, "/Shear")
    xf.AddTransformOp().Set(Gf.Matrix4d(1, 0, 0, 0, 0.6, 1, 0, 0, 0, 0, 1, 0, 0.5, 1, 2, 1))
    prim = make_light("rect", stage=st, path="/Shear/Light", translate=(0, 0, 0), rotate=(10, 20, 0))
    light = pack(prim)
    u, v = light.axis_u, light.axis_v
    assert abs(u @ v) > 0.1 * np.linalg.norm(u) * np.linalg.norm(v)  # a real parallelogram
    c = world(prim)[3, :3]
    p = c + 15.0 * light.direction + 2.0 * u
    n = _unit(c - p)
    assert np.allclose(model(light, p, n), true_planar(prim, p, n), rtol=0.02)
    for p in (c + 3.0 * light.direction, c + 1.0 * light.direction + 0.7 * u, c + 0.3 * light.direction - 0.4 * v):
        _, L1 = evaluate_lights([light], p[None])
        assert np.allclose(L1[0, 0], true_l1_planar(prim, p), rtol=0, atol=2e-3 * np.linalg.norm(L1[0, 0]))


def test_sphere_model_is_exact_facing_at_every_distance():
    """E/pi facing a sphere is L sin^2 t at any distance: the model has no near-field error."""
    light = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0)))
    for d in (0.55, 0.75, 1.0, 5.0):
        p = np.array([d, 0.0, 0.0])
        assert np.allclose(model(light, p, [-1.0, 0, 0]), 4.0 * np.array(COLOR) * 0.25 / d**2, rtol=1e-5)


def test_planar_l1_is_exact_in_the_near_field():
    """L1 is the exact irradiance vector / 2pi at any distance (here against quadrature); facing
    on the axis the emitter is wholly above the horizon, so E/pi is exact there too."""
    rng = np.random.default_rng(5)
    for kind in ("rect", "disk"):
        prim = make_light(kind)
        light = pack(prim)
        c = world(prim)[3, :3]
        for h in (0.75, 1.5):
            p = c + h * light.direction
            assert np.allclose(model(light, p, -light.direction), true_planar(prim, p, -light.direction), rtol=5e-3)
        for _ in range(4):
            p = c + rng.normal(size=3)
            p += (0.2 - min((p - c) @ light.direction, 0.0)) * light.direction  # lit side
            _, L1 = evaluate_lights([light], p[None])
            assert np.allclose(L1[0, 0], true_l1_planar(prim, p), rtol=0, atol=3e-3 * np.linalg.norm(L1[0, 0]))


def test_l0_is_at_least_the_true_mean_radiance():
    """L0 = |L1| >= (1/4pi) int L dw (the SH L0), checked against the quadrature solid angle."""
    for kind in ("rect", "disk"):
        prim = make_light(kind)
        light = pack(prim)
        c = world(prim)[3, :3]
        rng = np.random.default_rng(3)
        for _ in range(20):
            p = c + rng.normal(size=3) * 1.5
            if (p - c) @ light.direction <= 0.02:
                continue
            L0, _ = evaluate_lights([light], p[None])
            omega = _solid_angle(prim, p)
            assert L0[0, 0] >= light.colour[0] * omega / (4 * np.pi) * (1 - 1e-3)


def _solid_angle(prim, p, steps=300):
    """Solid angle of the emitter seen from p: sum of cos_e dA / r^2 (midpoint rule)."""
    q, n_e, dA = _emitter(prim, steps)
    v = q - p
    r2 = np.einsum("kj,kj->k", v, v)
    return float((np.maximum(-np.einsum("kj,kj->k", v, n_e), 0) / (r2 * np.sqrt(r2)) * dA).sum())


# ---------------------------------------------------------------------------------------------
# Robustness


def _all_kinds(light_range=1e4):
    st = new_stage()
    placed = [
        ("point", "/P", (0, 0, 0), (0, 0, 0)),
        ("spot", "/S", (1.5, 0.5, 0), (80, 0, 0)),
        ("rect", "/R", (-1, 1, 0.5), (0, 60, 0)),
        ("disk", "/D", (0.5, -1, -1), (-30, 0, 20)),
    ]
    return [
        pack(make_light(kind, stage=st, path=path, translate=t, rotate=r, light_range=light_range))
        for kind, path, t, r in placed
    ]


def test_never_negative_facing_anywhere():
    lights = _all_kinds(light_range=4.0)
    rng = np.random.default_rng(7)
    pts = rng.uniform(-3.5, 3.5, (20000, 3))
    pts[:200] = lights[0].position + rng.normal(size=(200, 3)) * 0.3  # inside the sphere
    rect = lights[2]
    pts[200:400] = (
        rect.position + rng.uniform(-1.2, 1.2, (200, 1)) * rect.axis_u + rng.uniform(-1.2, 1.2, (200, 1)) * rect.axis_v
    )  # in the rect's plane
    for single in [[lt] for lt in lights] + [lights]:
        L0, L1 = evaluate_lights(single, pts)
        assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
        assert np.all(L0 >= 0)
        normals = rng.normal(size=(len(pts), 3))
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        assert np.all(L0 + np.einsum("ncj,nj->nc", L1, normals) >= 0)
        for c in range(3):  # the worst normal
            mag = np.linalg.norm(L1[:, c], axis=1)
            away = -L1[:, c] / np.maximum(mag, 1e-300)[:, None]
            assert np.all(L0[:, c] + np.einsum("nj,nj->n", L1[:, c], away) >= 0)


def test_facing_away_reads_zero_in_the_far_field():
    light = pack(make_light("point", translate=(0, 0, 0)))
    L0, L1 = evaluate_lights([light], [[5.0, 0, 0]])
    assert np.allclose(L0[0] + L1[0, :, 0], 0.0, atol=2e-5 * L0.max())  # n = +x faces away


def _steps(values):
    return np.abs(np.diff(values, axis=0)).max()


def test_continuous_through_a_sphere_source_and_its_centre():
    for kind in ("point", "spot"):
        light = pack(make_light(kind, translate=(0, 0, 0), rotate=(0, 0, 0), cone=100.0))
        t = np.linspace(-1.5, 1.5, 20001)  # crosses the sphere (s = 0.5)
        for direction in ([0, 0, -1.0], [1.0, 0, 0], _unit(np.array([1.0, 1.0, -1.0]))):
            pts = t[:, None] * np.asarray(direction)
            L0, L1 = evaluate_lights([light], pts)
            assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
            scale = light.colour.max() / 2
            assert _steps(L0) < 5e-3 * scale and _steps(L1.reshape(len(t), -1)) < 5e-3 * scale
        L0, L1 = evaluate_lights([light], [[0.0, 0.0, 0.0]])
        assert np.all(np.isfinite(L0)) and np.allclose(L1, 0.0)
        if kind == "point":
            assert np.allclose(L0[0], light.colour / 2, rtol=2e-5)


def test_planar_lights_finite_in_their_plane_and_continuous_across_it_outside():
    for kind in ("rect", "disk"):
        light = pack(make_light(kind))
        c, n, u = light.position, light.direction, light.axis_u
        # through the plane beside the emitter: continuous, 0 in the plane
        t = np.linspace(-1.0, 1.0, 4001)
        pts = c + 2.0 * u + t[:, None] * n
        L0, L1 = evaluate_lights([light], pts)
        assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
        assert _steps(L0) < 5e-3 * light.colour.max() and _steps(L1.reshape(len(t), -1)) < 5e-3 * light.colour.max()
        # in the plane, on the emitter, on its edge and corner: finite; from the lit side the
        # limit at the centre is the hemisphere (L0 = L/2, L1 = L/2 toward it)
        on_plane = np.array([c, c + 0.5 * u, c + u, c + u + light.axis_v, c + 3 * u])
        L0, L1 = evaluate_lights([light], on_plane)
        assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
        L0, L1 = evaluate_lights([light], [c + 1e-6 * n])
        assert np.allclose(L0[0], light.colour / 2, rtol=1e-3)
        assert np.allclose(L1[0] @ -n, light.colour / 2, rtol=1e-3)
        L0, _ = evaluate_lights([light], [c - 1e-3 * n])
        assert np.all(L0 == 0)  # one-sided: nothing behind


def test_range_edge_is_continuous_and_exactly_zero_beyond():
    for kind in ("point", "spot", "rect", "disk"):
        light = pack(make_light(kind, light_range=6.0, rotate=(0, 0, 0), translate=(0, 0, 0)))
        far = pack(make_light(kind, light_range=1e4, rotate=(0, 0, 0), translate=(0, 0, 0)))
        d = np.linspace(2.0, 7.0, 5001)
        pts = d[:, None] * np.array([0, 0, -1.0])  # along the emission axis
        L0, L1 = evaluate_lights([light], pts)
        F0, _ = evaluate_lights([far], pts)
        assert np.allclose(L0[d <= 3.0], F0[d <= 3.0], rtol=1e-6)  # window is 1 to R/2
        assert np.all(L0[d >= 6.0] == 0) and np.all(L1[d >= 6.0] == 0)
        assert np.all(np.diff(L0[:, 0]) <= 1e-12)  # fades monotonically
        assert _steps(L0) < 2e-3 * L0.max()


def test_spot_is_exactly_zero_outside_its_cone_and_follows_usdlux_inside():
    prim = make_light("spot", translate=(0, 0, 0), rotate=(0, 0, 0), cone=30.0, softness=0.5, radius=0.01)
    light = pack(prim)
    assert light.kind == "spot"
    shaping = Shaping(axis=np.array([0, 0, -1.0]), cone_angle=30.0, softness=0.5)
    ang = np.radians(np.linspace(0.0, 180.0, 181))
    dirs = np.stack([np.sin(ang), np.zeros_like(ang), -np.cos(ang)], axis=1)
    L0, L1 = evaluate_lights([light], 5.0 * dirs)
    assert np.all(L0[ang > np.radians(30.0)] == 0) and np.all(L1[ang > np.radians(30.0)] == 0)
    point = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0), radius=0.01))
    P0, _ = evaluate_lights([point], 5.0 * dirs)
    assert np.allclose(L0, P0 * shaping.factor(dirs), rtol=1e-4, atol=1e-6 * P0.max())


def test_kinds_from_usdlux():
    st = new_stage(mpu=0.01)
    cone180 = make_light("spot", stage=st, path="/Wide", cone=180.0)
    assert pack(cone180).kind == "point"
    tap = make_light("point", stage=st, path="/Tap", radius=2.0)
    UsdLux.SphereLight(tap).CreateTreatAsPointAttr(True)
    assert pack(tap).size == pytest.approx(2.0) and np.allclose(pack(tap).colour, 4.0 * np.array(COLOR), rtol=1e-6)
    zero = make_light("point", stage=st, path="/Zero", radius=0.0, normalize=True)
    p = pack(zero)
    assert p.size == pytest.approx(1.0)  # 1 cm in a centimetre stage
    assert np.allclose(p.colour * np.pi * p.size**2, 4.0 * np.array(COLOR) / 4, rtol=1e-6)  # I = L / 4
    assert pack(make_light("rect", stage=st, path="/Rect")).kind == "rect"
    assert pack(make_light("disk", stage=st, path="/Disk")).kind == "disk"


# ---------------------------------------------------------------------------------------------
# Range


def test_range_from_brightness_cutoff_when_not_authored():
    prim = make_light("point", light_range=None, translate=(0, 0, 0), rotate=(0, 0, 0))
    light = pack(prim)
    expect = 0.5 * np.sqrt(4.0 * max(COLOR) / DEFAULT_CUTOFF)  # R = s sqrt(max L / c)
    assert light.range == pytest.approx(expect, rel=1e-6)
    # meaning: the far-field E/pi facing the light (brightest channel) is the cutoff at R
    unwindowed = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0)))
    assert model(unwindowed, [light.range, 0, 0], [-1.0, 0, 0]).max() == pytest.approx(DEFAULT_CUTOFF, rel=1e-5)
    prim.CreateAttribute(schema.PLV_CUTOFF, Sdf.ValueTypeNames.Float).Set(0.01)
    assert pack(prim).range == pytest.approx(0.5 * np.sqrt(4.0 / 0.01), rel=1e-6)
    rect = pack(make_light("rect", light_range=None))
    assert rect.range == pytest.approx(np.sqrt(4.0 * 2.0 / (np.pi * DEFAULT_CUTOFF)), rel=1e-6)
    disk = pack(make_light("disk", light_range=None))
    assert disk.range == pytest.approx(0.5 * np.sqrt(4.0 / DEFAULT_CUTOFF), rel=1e-6)


def test_authored_range_is_respected():
    prim = make_light("rect", light_range=3.25)
    light = pack(prim)
    assert light.range == pytest.approx(3.25, rel=1e-6)
    L0, _ = evaluate_lights([light], [light.position + 3.26 * light.direction, light.position + 1.0 * light.direction])
    assert np.all(L0[0] == 0) and np.all(L0[1] > 0)


# ---------------------------------------------------------------------------------------------
# Authoring


def test_author_and_read_authored_round_trip(tmp_path):
    lights, paths = [], []
    st = new_stage()
    for kind in ("point", "spot", "rect", "disk"):
        prim = make_light(kind, stage=st, path=f"/{kind.title()}", light_range=None)
        lights.append(pack(prim))
        paths.append(str(prim.GetPath()))
    layer = Sdf.Layer.CreateNew(str(tmp_path / "packed.usda"))
    for light, path in zip(lights, paths):
        author(layer, light, path)
    layer.Save()
    # A stage of the packed layer alone: the runtime has only these attributes (overs, no lights).
    runtime = Usd.Stage.Open(str(tmp_path / "packed.usda"))
    back = [read_authored(runtime.GetPrimAtPath(p)) for p in paths]
    assert not runtime.GetPrimAtPath(paths[0]).HasAPI(UsdLux.LightAPI)
    for a, b in zip(lights, back):
        assert a.kind == b.kind and a.range == b.range and a.cos_cone == b.cos_cone
        for name in ("position", "colour", "direction", "axis_u", "axis_v"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        assert a.size == b.size and a.cos_smooth == b.cos_smooth
    pts = np.random.default_rng(0).uniform(-3, 3, (5000, 3))
    A0, A1 = evaluate_lights(lights, pts)
    B0, B1 = evaluate_lights(back, pts)
    assert np.array_equal(A0, B0) and np.array_equal(A1, B1)
    # authoring onto the stage's own layer works too, and re-authoring overwrites
    author(st.GetRootLayer(), lights[0], paths[0])
    author(st.GetRootLayer(), lights[0], paths[0])
    assert read_authored(st.GetPrimAtPath(paths[0])).kind == "point"


def test_read_authored_needs_the_packed_attributes():
    prim = make_light("point")
    with pytest.raises(BakeError, match="/Light.*pointLightVolume:packed"):
        read_authored(prim)


# ---------------------------------------------------------------------------------------------
# Errors


def test_errors_name_the_prim():
    st = new_stage()
    cyl = UsdLux.CylinderLight.Define(st, "/Cyl").GetPrim()
    cyl.AddAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    with pytest.raises(BakeError, match="/Cyl.*SphereLight, RectLight and DiskLight"):
        pack(cyl)
    plain = UsdLux.SphereLight.Define(st, "/Plain").GetPrim()
    with pytest.raises(BakeError, match="/Plain.*PointLightVolumeAPI"):
        pack(plain)
    bad = make_light("point", stage=st, path="/Inf")
    UsdLux.LightAPI(bad).GetIntensityAttr().Set(float("inf"))
    with pytest.raises(BakeError, match="/Inf.*not finite"):
        pack(bad)
    neg = make_light("point", stage=st, path="/Neg", light_range=-1.0)
    with pytest.raises(BakeError, match="/Neg.*range"):
        pack(neg)
    cut = make_light("point", stage=st, path="/Cut", light_range=None)
    cut.CreateAttribute(schema.PLV_CUTOFF, Sdf.ValueTypeNames.Float).Set(0.0)
    with pytest.raises(BakeError, match="/Cut.*brightnessCutoff"):
        pack(cut)
    flat = make_light("rect", stage=st, path="/Flat", width=0.0)
    with pytest.raises(BakeError, match="/Flat.*zero area"):
        pack(flat)
    inverted = make_light("rect", stage=st, path="/Inverted", width=-1.0)
    with pytest.raises(BakeError, match="/Inverted.*width"):
        pack(inverted)
    dark = make_light("point", stage=st, path="/Dark")
    UsdLux.LightAPI(dark).GetColorAttr().Set(Gf.Vec3f(-1, 0, 0))
    with pytest.raises(BakeError, match="/Dark.*negative"):
        pack(dark)


def test_focus_is_reported_as_not_packed(caplog):
    prim = make_light("spot")
    UsdLux.ShapingAPI(prim).CreateShapingFocusAttr(2.0)
    with caplog.at_level("WARNING", logger="usdlightvol"):
        pack(prim)
    assert "/Light" in caplog.text and "focus" in caplog.text


def test_pack_stage_and_the_sample():
    st = new_stage()
    make_light("point", stage=st, path="/A")
    hidden = make_light("disk", stage=st, path="/Hidden")
    UsdGeom.Imageable(hidden).MakeInvisible()
    UsdLux.DomeLight.Define(st, "/Dome")
    assert [lt.path for lt in pack_stage(st)] == ["/A"]
    sample = Path(__file__).resolve().parents[2] / "samples" / "pointlights" / "pointlights.usda"
    lights = pack_stage(Usd.Stage.Open(str(sample)))
    assert sorted(lt.kind for lt in lights) == ["disk", "point", "rect", "spot"]
    assert all(lt.range > 0 for lt in lights)


# ---------------------------------------------------------------------------------------------
# Speed


def test_speed_1e5_points_x_128_lights():
    rng = np.random.default_rng(1)
    lights = []
    for i in range(128):
        kind = ("point", "spot", "rect", "disk")[i % 4]
        pos = rng.uniform(-10, 10, 3)
        axis = _unit(rng.normal(size=3))
        u, v = _frame(axis) if kind in ("rect", "disk") else (np.zeros(3), np.zeros(3))
        lights.append(PackedLight(kind, pos, rng.uniform(0.5, 2, 3), 40.0, axis, 0.5, 0.7, 0.2, 0.3 * u, 0.2 * v))
    pts = rng.uniform(-10, 10, (100_000, 3))
    t = time.perf_counter()
    L0, L1 = evaluate_lights(lights, pts)
    dt = time.perf_counter() - t
    print(f"\n1e5 points x 128 lights: {dt:.2f} s, {len(pts) * 128 / dt / 1e6:.1f} M point-lights/s")
    assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1)) and L0.max() > 0
    assert dt < 20.0


def test_packer_and_bake_read_lights_through_one_reader():
    """A mirrored RectLight (scale -1 on X) still emits along its local -Z, for the packer as
    for the bake; a spot's cone and a sphere's normalized radiance agree with the bake's light."""
    from usdlightvol.lights.usdlux import read_light as read_usdlux_light

    st = new_stage()
    rect = UsdLux.RectLight.Define(st, "/R")
    rect.CreateWidthAttr(1.0)
    rect.CreateHeightAttr(0.5)
    UsdGeom.XformCommonAPI(rect).SetScale(Gf.Vec3f(-1, 1, 1))
    UsdGeom.XformCommonAPI(rect).SetTranslate(Gf.Vec3d(0, 2, 0))
    spot = UsdLux.SphereLight.Define(st, "/S")
    spot.CreateRadiusAttr(0.2)
    spot.CreateNormalizeAttr(True)
    UsdLux.ShapingAPI.Apply(spot.GetPrim()).CreateShapingConeAngleAttr(30.0)
    for prim in (rect.GetPrim(), spot.GetPrim()):
        prim.AddAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    xf = UsdGeom.XformCache()
    packed_r = read_light(rect.GetPrim(), xf)
    assert np.allclose(packed_r.direction, [0, 0, -1.0], atol=1e-6)
    bake_r = read_usdlux_light(rect.GetPrim(), xf, Usd.TimeCode.Default(), None)
    assert np.allclose(bake_r.normal, packed_r.direction, atol=1e-6)
    packed_s = read_light(spot.GetPrim(), xf)
    bake_s = read_usdlux_light(spot.GetPrim(), xf, Usd.TimeCode.Default(), None)
    assert packed_s.kind == "spot" and packed_s.cos_cone == pytest.approx(np.cos(np.radians(30.0)), rel=1e-6)
    assert np.allclose(packed_s.colour, bake_s.radiance, rtol=1e-6)
    assert np.allclose(bake_s.radiance, 1.0 / (4 * np.pi * 0.04), rtol=1e-6)
