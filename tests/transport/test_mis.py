"""Multiple importance sampling: the power heuristic's weights, and MIS estimates (light
sampling + direction sampling) against independent answers: an HDRI with a 0.5-degree sun
integrated over its own texels, area lights next to the probe, several light samples per
direction sample."""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, UsdLux

from tests.support.bench import transport_cases
from tests.support.scenes import material, new_stage, place, probe_sh, quad
from tests.support.stats import within_sigmas
from usdlightvol.numeric import sampling
from usdlightvol.transport import integrator as integrate


def test_power_heuristic_weights_sum_to_one():
    rng = np.random.default_rng(0)
    a, b = rng.exponential(size=1000), rng.exponential(size=1000)
    assert np.allclose(sampling.power_heuristic(a, b) + sampling.power_heuristic(b, a), 1.0)
    assert np.allclose(sampling.power_heuristic(a, b), a**2 / (a**2 + b**2))
    assert np.all(sampling.power_heuristic(np.full(3, np.inf), np.array([0.0, 1.0, 1e9])) == 1.0)
    assert np.all(sampling.power_heuristic(np.zeros(3), np.array([0.0, 1.0, 5.0])) == 0.0)
    assert np.all(sampling.power_heuristic(np.array([1.0, 2.0]), np.zeros(2)) == 1.0)


def test_hdri_with_sun_matches_its_own_texels(tmp_path):
    """A lat-long sky with a 0.5-degree sun carrying 3x the sky's horizontal irradiance: L0 and
    L1 at probes within 1.5% of mean L0 of the texture integrated over its texels."""
    h, w = 1024, 2048
    solid, mom = transport_cases.latlong_texel_moments(h, w)  # exact, per texel
    lat = np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi
    lon = np.pi - (np.arange(w) + 0.5) / w * 2 * np.pi
    LAT, LON = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(LAT) * np.sin(LON), np.sin(LAT), np.cos(LAT) * np.cos(LON)], -1)
    sky = np.where(LAT > 0, 0.5 + 0.5 * np.sin(LAT), 0.1)[..., None] * np.array([0.6, 0.8, 1.0])
    sun = np.array([0.3, 0.6, -0.74]) / np.linalg.norm([0.3, 0.6, -0.74])
    in_sun = d @ sun >= np.cos(np.radians(0.25))
    e_sky = float((sky[..., 1] * solid * np.maximum(d[..., 1], 0)).sum())
    img = sky.copy()
    img[in_sun] = 3 * e_sky / float((solid * (d @ sun))[in_sun].sum())
    img = img.astype(np.float32)
    out = oiio.ImageOutput.create(str(tmp_path / "sky.exr"))
    out.open(str(tmp_path / "sky.exr"), oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()
    img = img.astype(np.float64)
    L0_ref = (img * solid[..., None]).sum(axis=(0, 1)) / (4 * np.pi)
    L1_ref = np.einsum("hwc,hwk->ck", img, mom) / (2 * np.pi)
    st = new_stage(str(tmp_path / "s.usda"))
    UsdLux.DomeLight.Define(st, "/Sky").CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
    pts = np.random.default_rng(0).uniform(-1, 1, (16, 3))
    L0, L1, _ = probe_sh(st, pts, samples=1024)
    m = L0_ref.mean()
    assert np.sqrt(np.mean((L0 - L0_ref) ** 2)) < 0.015 * m
    assert np.sqrt(np.mean((L1 - L1_ref) ** 2)) < 0.015 * m


def _rect_sh(centre_y, half, L, k=400):
    """L0, L1 at the origin of a square light at height y facing down, by quadrature."""
    s = (np.arange(k) + 0.5) / k * 2 * half - half
    X, Z = np.meshgrid(s, s)
    q = np.stack([X.ravel(), np.full(X.size, centre_y), Z.ravel()], 1)
    r = np.linalg.norm(q, axis=1)
    wdir = q / r[:, None]
    dw = wdir[:, 1] * (2 * half / k) ** 2 / r**2
    return L * dw.sum() / (4 * np.pi), L * (wdir * dw[:, None]).sum(0) / (2 * np.pi)


@pytest.mark.parametrize("probe_light_samples", [1, 4])
def test_large_close_rect_light_with_mis(monkeypatch, probe_light_samples):
    """A 4 m rect light 0.3 m above the probe (the direction technique finds it often) over a
    black floor far below: both techniques weighted, L0 and L1 against quadrature."""
    monkeypatch.setattr(integrate, "PROBE_LIGHT_SAMPLES", probe_light_samples)
    st = new_stage()
    light = place(UsdLux.RectLight.Define(st, "/Rect"), translate=(0, 0.3, 0), rotate=(-90, 0, 0))
    light.CreateWidthAttr(4.0)
    light.CreateHeightAttr(4.0)
    light.CreateIntensityAttr(3.0)
    sphere = place(UsdLux.SphereLight.Define(st, "/Ball"), translate=(0.0, -0.5, 0.0))
    sphere.CreateRadiusAttr(0.3)
    sphere.CreateColorAttr(Gf.Vec3f(0, 0, 1))  # blue: separate from the rect (red)
    sphere.CreateIntensityAttr(2.0)
    light.CreateColorAttr(Gf.Vec3f(1, 0, 0))
    L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=16384)
    r0, r1 = _rect_sh(0.3, 2.0, 3.0)
    assert L0[0, 0] == pytest.approx(r0, rel=0.01)
    assert np.allclose(L1[0, 0], r1, atol=0.01 * r0)
    t = np.arcsin(0.3 / 0.5)
    assert L0[0, 2] == pytest.approx(2.0 * (1 - np.cos(t)) / 2, rel=0.01)
    assert np.allclose(L1[0, 2], [0, -2.0 * np.sin(t) ** 2 / 2, 0], atol=0.01 * L0[0, 2])


def test_emissive_mesh_seen_close_and_far_with_mis():
    """A large emissive ceiling close above (direction sampling matters) over a black floor:
    L0 is its solid angle x radiance / 4pi from every probe (an infinite-ish plane: 1/2 of
    the sphere minus the corner terms, by quadrature)."""
    st = new_stage()
    quad(st, "/Ceiling", (0, 0.2, 0), 3.0, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (2.0,) * 3))
    L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=16384)
    r0, r1 = _rect_sh(0.2, 3.0, 2.0)
    assert L0[0, 0] == pytest.approx(r0, rel=0.01)
    assert np.allclose(L1[0, 0], r1, atol=0.01 * r0)


def test_light_sampling_alone_agrees_with_mis():
    """mis=False (the bake option; the benchmark's "no MIS" rows) is unbiased too: a rect light and an
    emissive quad over a floor, both estimators agree within their errors."""
    from pxr import UsdLux

    from tests.support.scenes import material, new_stage, place, quad

    st = new_stage()
    quad(st, "/Floor", (0, 0, 0), 2.0, normal_axis=1, up=True, mat=material(st, "/G", (0.6, 0.6, 0.6)))
    quad(st, "/Glow", (0.8, 1.5, 0), 0.3, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (4.0, 4.0, 4.0)))
    rect = place(UsdLux.RectLight.Define(st, "/Rect"), translate=(-0.6, 1.2, 0.2), rotate=(-90, 0, 0))
    rect.CreateWidthAttr(0.5)
    rect.CreateHeightAttr(0.5)
    rect.CreateIntensityAttr(8.0)
    pts = np.array([[0.0, 0.5, 0.0], [0.7, 1.2, 0.1], [-0.6, 0.9, 0.3]])
    out = []
    for mis in (True, False):
        out.append(probe_sh(st, pts, samples=2048, seed=5, mis=mis)[2])
    a, b = out
    assert within_sigmas(a.L0, b.L0, np.hypot(a.se_L0, b.se_L0), 4)
    assert within_sigmas(a.L1, b.L1, np.hypot(a.se_L1, b.se_L1), 4, slack=1e-12)
    assert not np.allclose(a.L0, b.L0)  # two different estimators
