"""Baked shadow masks (shadowmask.py): the visible fraction of an emitter against closed forms
and an Embree-free quadrature, its standard error, its range, the blur, and the run-time
shadow factor of pointlights.evaluate_lights."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd

from tests.support.bench import cases
from tests.support.stats import within_sigmas
from usdlightvol import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.pipeline.shadowmask import visible_fraction
from usdlightvol.runtime.pointlights import PackedLight, evaluate_lights
from usdlightvol.store.shadowatlas import blur
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.inputs import check_light, check_volume

CENTRE, RADIUS = cases.CENTRE, cases.RADIUS  # the sphere light of cases.sphere()


def test_half_occluded_sphere_reads_one_half():
    """The plane x = 0 through the light's centre and each receiver splits the cone the sphere
    subtends into two mirror halves; the occluder hides every direction with x > 0: V = 1/2."""
    p = np.stack([np.zeros(9), np.linspace(-1.5, 1.5, 9), np.linspace(-1.0, 0.5, 9)], 1)
    f, se = visible_fraction(cases.half_plane(), cases.sphere(), p, samples=256)
    assert np.all(np.abs(f - 0.5) <= 0.02 * 0.5)
    assert np.all(np.isfinite(se)) and np.all(se >= 0)


@pytest.mark.parametrize("kind", ["rect", "disk"])
def test_half_occluded_rect_and_disk_read_one_half(kind):
    """A rect (spherical-rectangle sampled near, area sampled far) and a disk (area sampled)
    facing receivers on their axis, symmetric about x = 0: the half-plane hides half."""
    light = AreaLight(
        "/A", np.ones(3), centre=CENTRE.copy(), ex=np.array([0.6, 0, 0]), ey=np.array([0, 0.4, 0]), shape=kind
    )
    assert light.normal[2] < 0  # emits down toward z < 3
    p = np.stack([np.zeros(5), np.zeros(5), np.array([-20.0, -5.0, 0.0, 0.5, 0.9])], 1)
    f, _ = visible_fraction(cases.half_plane(), light, p, samples=512)
    assert np.all(np.abs(f - 0.5) <= 0.01), f


def test_disk_occluder_gives_the_spherical_cap_fraction():
    """An on-axis disk of angular radius a inside the sphere's cone of angular radius t hides
    the cap 1 - cos a of the cone's 1 - cos t: V = 1 - (1 - cos a) / (1 - cos t)."""
    zs = np.array([-2.0, -1.0, 0.0, 0.5])
    p = np.stack([np.zeros(4), np.zeros(4), zs], 1)
    h, occ_r = 1.5, 0.15  # occluder at z = 1.5
    f, se = visible_fraction(cases.disk_occluder(occ_r, h), cases.sphere(), p, samples=1024)
    d = CENTRE[2] - zs
    one_minus_cos_t = 1 - np.sqrt(1 - (RADIUS / d) ** 2)
    one_minus_cos_a = 1 - (h - zs) / np.hypot(h - zs, occ_r)
    exact = 1 - one_minus_cos_a / one_minus_cos_t
    assert np.all((exact > 0.2) & (exact < 0.95))  # partial occlusion at every point
    assert np.all(np.abs(f - exact) <= 0.02 * exact), (f, exact)
    assert within_sigmas(f, exact, se, 4, slack=2e-3)


def test_off_axis_fractions_match_quadrature_with_honest_errors():
    rng = np.random.default_rng(3)
    z = rng.uniform(-1.0, 0.6, 8)
    half_width = (1.0 - z) * RADIUS / (CENTRE[2] - z)  # the penumbra's half-width at x = 0
    p = np.column_stack([rng.uniform(-0.8, 0.8, 8) * half_width, rng.uniform(-1, 1, 8), z])
    f, se = visible_fraction(cases.half_plane(), cases.sphere(), p, samples=2048, seed=5)
    exact = np.array([cases.exact_half_plane(q) for q in p])
    assert np.all((exact > 0.02) & (exact < 0.98))
    assert np.all(np.abs(f - exact) <= 0.02 * np.maximum(exact, 0.1)), (f, exact)
    assert np.sqrt(np.mean((f - exact) ** 2)) <= 3 * np.sqrt(np.mean(se**2)) + 1e-4
    assert np.all(se > 0)


def test_masks_are_finite_and_in_unit_range():
    """Random triangles, receivers everywhere (inside the sphere, behind a one-sided rect, on
    the occluders' planes): V finite in [0, 1], errors finite and >= 0."""
    rng = np.random.default_rng(11)
    v = rng.uniform(-2, 4, (300, 3))
    tracer = Tracer(v, rng.integers(0, 300, (100, 3)))
    p = np.vstack([rng.uniform(-2, 4, (400, 3)), CENTRE + [0.1, 0, 0], CENTRE, [[0, 0, 5.0]]])
    lights = [
        cases.sphere(),
        AreaLight(
            "/R", np.ones(3), centre=CENTRE.copy(), ex=np.array([0.5, 0, 0]), ey=np.array([0, 0.5, 0]), shape="rect"
        ),
        AreaLight(
            "/D", np.ones(3), centre=CENTRE.copy(), ex=np.array([0.3, 0, 0]), ey=np.array([0, 0.3, 0.1]), shape="disk"
        ),
    ]
    for light in lights:
        f, se = visible_fraction(tracer, light, p, samples=64)
        assert np.all(np.isfinite(f)) and f.min() >= 0 and f.max() <= 1
        assert np.all(np.isfinite(se)) and se.min() >= 0
        assert 0 < f.mean() < 1  # some shadow, some light
    f, _ = visible_fraction(tracer, lights[1], np.array([[0, 0, 5.0]]), samples=64)
    assert f[0] == 1.0  # behind the rect: nothing to hide


def test_blur_kernel_weights_and_constants():
    res = (5, 4, 3)
    one = np.zeros((60, 1))
    one[2 + 5 * (1 + 4 * 1)] = 1.0  # voxel (2, 1, 1)
    b = blur(one, res).reshape(3, 4, 5)
    w = np.array([0.25, 0.5, 0.25])
    expect = np.zeros((3, 4, 5))
    expect[0:3, 0:3, 1:4] = w[:, None, None] * w[None, :, None] * w[None, None, :]
    assert np.allclose(b, expect)
    assert np.allclose(blur(np.full((60, 4), 0.3), res), 0.3)
    rng = np.random.default_rng(0)
    x = blur(rng.uniform(0, 1, (60, 4)), res)
    assert x.min() >= 0 and x.max() <= 1


def test_shadow_factor_multiplies_each_light():
    lights = [
        PackedLight("point", np.array([0.0, 0, 0]), np.array([5.0, 4, 3]), 50.0, size=0.2, path="/a"),
        PackedLight("point", np.array([3.0, 0, 0]), np.array([1.0, 2, 3]), 50.0, size=0.3, path="/b"),
    ]
    p = np.random.default_rng(1).uniform(-4, 4, (200, 3))
    a0, a1 = evaluate_lights(lights[:1], p, dtype=np.float64)
    b0, b1 = evaluate_lights(lights[1:], p, dtype=np.float64)
    f = np.random.default_rng(2).uniform(0, 1, (200, 2))
    s0, s1 = evaluate_lights(lights, p, dtype=np.float64, shadow=f)
    assert np.allclose(s0, f[:, :1] * a0 + f[:, 1:] * b0, rtol=1e-9, atol=1e-12)
    assert np.allclose(s1, f[:, :1, None] * a1 + f[:, 1:, None] * b1, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError):
        evaluate_lights(lights, p, shadow=f[:, :1])


def _stage_from(text: str) -> Usd.Stage:
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.ImportFromString("#usda 1.0\n" + text)
    return Usd.Stage.Open(layer)


@pytest.mark.parametrize(
    "line, needle",
    [
        (
            'string lightVolume:shadowsScale = "2"',
            "lightVolume:shadowsScale is authored as string; the schema declares float",
        ),
        ("float lightVolume:shadowsScale = 0", "lightVolume:shadowsScale must be > 0"),
        ("double lightVolume:shadowsScale = -1", "lightVolume:shadowsScale must be > 0"),
    ],
)
def test_shadows_scale_is_checked(line, needle):
    stage = _stage_from('def Xform "Vol" (prepend apiSchemas = ["LightVolumeAPI"])\n{\n    ' + line + "\n}\n")
    with pytest.raises(BakeError, match=needle) as e:
        check_volume(stage.GetPrimAtPath("/Vol"))
    assert str(e.value).startswith("/Vol: ")
    ok = _stage_from(
        'def Xform "Vol" (prepend apiSchemas = ["LightVolumeAPI"])\n{\n    half lightVolume:shadowsScale = 0.5\n}\n'
    )
    check_volume(ok.GetPrimAtPath("/Vol"))  # any float precision


def test_baked_shadows_is_checked():
    stage = _stage_from(
        'def SphereLight "Lamp" (prepend apiSchemas = ["PointLightVolumeAPI"])\n{\n'
        "    int pointLightVolume:bakedShadows = 1\n}\n"
    )
    with pytest.raises(BakeError, match="bakedShadows is authored as int; the schema declares bool"):
        check_light(stage.GetPrimAtPath("/Lamp"))


def test_lights_sharing_a_slot_fill_their_own_ranges():
    """Two far-apart lights in slot 0 over the half-plane occluder: the one over x > 0 is hidden
    from every receiver below the plane near it (V = 0), the one over x < 0 is not (V = 1);
    voxels beyond both ranges stay 1 and are not traced."""
    from usdlightvol.pipeline.shadowmask import bake_volume
    from usdlightvol.usd.volumes import LightVolume

    world = np.diag([24.0, 4.0, 4.0, 1.0])
    world[3, :3] = (0.0, 0.0, -1.0)  # x in [-12, 12], z in [-3, 1]
    vol = LightVolume("/V", world, (24, 4, 4))
    a = PackedLight("point", np.array([-5.0, 0, 3]), np.ones(3), 5.0, size=0.3, path="/A", shadow_slot=0)
    b = PackedLight("point", np.array([5.0, 0, 3]), np.ones(3), 5.0, size=0.3, path="/B", shadow_slot=0)
    mask = bake_volume(vol, 1.0, [a, b], cases.half_plane(), np.zeros(3), samples=64)
    assert mask.lights[0] == ["/A", "/B"] and not any(mask.lights[1:])
    p = vol.centres_world()
    v = mask.values[:, 0]
    da, db = np.linalg.norm(p - a.position, axis=1), np.linalg.norm(p - b.position, axis=1)
    assert np.all(v[da < 5.0] == 1.0)
    assert np.all(v[(db < 5.0) & (p[:, 0] > 1.0)] == 0.0)
    reach = 5.0 + 0.5 * np.sqrt(3.0)  # range + half a voxel's diagonal (1 m voxels)
    far = np.minimum(da, db) >= reach
    assert far.any() and np.all(v[far] == 1.0) and np.all(mask.stderr[far] == 0.0)
    assert np.all(mask.values[:, 1:] == 1.0)
    assert mask.pairs == int((~far).sum())
