"""The one light interface: each light's direction sampling against its own pdf(), the pdf's
integral over the sphere, hit() against the sampled points, power against the radiometry."""

import numpy as np
import pytest

from tests.support.stats import chi_square
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.numeric import sampling

P = np.array([0.3, -0.2, 0.1])


def _lights():
    rect_near = AreaLight(
        "/RectNear",
        np.array([2.0, 1.0, 0.5]),
        centre=np.array([0.0, 1.0, 0.0]),
        ex=np.array([0.6, 0, 0]),
        ey=np.array([0, 0, -0.4]),
        shape="rect",
    )
    rect_far = AreaLight(
        "/RectFar",
        np.array([2.0, 1.0, 0.5]),
        centre=np.array([0.0, 9.0, 0.0]),
        ex=np.array([0.2, 0, 0]),
        ey=np.array([0, 0, -0.1]),
        shape="rect",
    )
    disk = AreaLight(
        "/Disk",
        np.ones(3),
        centre=np.array([0.5, 1.5, 0.2]),
        ex=np.array([0.5, 0, 0]),
        ey=np.array([0, 0, -0.5]),
        shape="disk",
    )
    cyl = AreaLight(
        "/Cyl",
        np.ones(3),
        centre=np.array([0.0, 0.8, 0.0]),
        ex=np.array([0.8, 0, 0]),
        ey=np.array([0, 0.2, 0]),
        ez=np.array([0, 0, 0.2]),
        shape="cylinder",
    )
    sphere = SphereLight("/Sphere", np.ones(3), centre=np.array([1.0, 1.0, -0.5]), radius=0.6)
    distant = DistantLight("/Sun", np.ones(3), direction=np.array([0.0, 0.8, 0.6]), angle=np.radians(20.0))
    rng = np.random.default_rng(3)
    tex = rng.random((16, 32, 3)) ** 3
    dome = DomeLight("/Dome", np.ones(3), texture=tex)
    return [rect_near, rect_far, disk, cyl, sphere, distant, dome]


LIGHTS = _lights()
IDS = [light.path for light in LIGHTS]


def _sample(light, n=200_000, seed=1):
    p = np.tile(P, (n, 1))
    u = np.random.default_rng(seed).random((n, 2))
    return p, light.sample(p, u)


@pytest.mark.parametrize("light", LIGHTS, ids=IDS)
def test_sample_pdf_matches_pdf_and_value(light):
    p, s = _sample(light, 20_000)
    ok = s.pdf > 0
    assert ok.mean() > (0.4 if light.kind == "area" and light.shape == "cylinder" else 0.9)
    assert np.allclose(light.pdf(p[ok], s.wi[ok]), s.pdf[ok], rtol=1e-6)
    # value = Li / pdf, Li being what a ray along wi sees
    if light.kind == "dome":
        li = light.radiance_along(s.wi[ok])
    elif light.kind == "distant":
        li = np.broadcast_to(light.radiance, (ok.sum(), 3))
    else:
        t, li = light.hit(p[ok], s.wi[ok])
        good = np.isfinite(t)
        assert good.mean() > 0.999
        assert np.allclose(t[good], s.dist[ok][good], rtol=1e-6, atol=1e-9)
        li, ok_rows = li[good], np.nonzero(ok)[0][good]
        assert np.allclose(s.value[ok_rows] * s.pdf[ok_rows, None], li, rtol=1e-6)
        return
    assert np.allclose(s.value[ok] * s.pdf[ok, None], li, rtol=1e-6)


@pytest.mark.parametrize("light", LIGHTS, ids=IDS)
def test_pdf_integrates_to_one(light):
    """Over the sphere by quasi-random uniform directions (the sphere is 4pi sr)."""
    n = 1 << 20
    w = sampling.uniform_sphere(sampling.sobol_table(n, 2, 5))
    integral = light.pdf(np.tile(P, (n, 1)), w).mean() * 4 * np.pi
    # sampling by area, a cylinder's far half yields invalid samples: the pdf integrates to
    # the fraction of valid ones
    _, s = _sample(light, 100_000)
    valid = float((s.pdf > 0).mean())
    assert valid == 1.0 or light.path == "/Cyl"
    integral /= valid
    # small solid angles: fewer hits; the cylinder's area pdf has integrable 1/cos peaks at
    # its silhouette, which converge slowly
    tol = {"/Sun": 0.01, "/RectFar": 0.01, "/Cyl": 0.02}.get(light.path, 0.005)
    assert integral == pytest.approx(1.0, abs=tol)


@pytest.mark.parametrize("light", LIGHTS, ids=IDS)
def test_direction_sampling_chi_square(light):
    """Sampled directions binned in (cos theta, phi) about the direction to the light against
    the counts pdf() predicts for each bin (midpoint quadrature on a fine sub-grid)."""
    n = 200_000
    p, s = _sample(light, n, seed=7)
    ok = s.pdf > 0
    c, _ = light.bounds()
    axis = (c - P) / np.linalg.norm(c - P) if np.isfinite(light.bounds()[1]) else np.array([0.0, 1.0, 0.0])
    if light.kind == "distant":
        axis = light.direction
    t, b = sampling.orthonormal_basis(axis[None, :])
    t, b = t[0], b[0]

    def coords(w):
        return np.clip(w @ axis, -1, 1), np.arctan2(w @ b, w @ t) % (2 * np.pi)

    # bins in cos theta over the range the samples occupy, 8 in phi
    cz, ph = coords(s.wi[ok])
    lo = cz.min()
    nz, nphi, sub = 10, 8, 64
    z_edges = np.linspace(lo, 1.0, nz + 1)
    ph_edges = np.linspace(0, 2 * np.pi, nphi + 1)
    counts, _, _ = np.histogram2d(cz, ph, bins=[z_edges, ph_edges])
    zz = z_edges[0] + (np.arange(nz * sub) + 0.5) * (1 - lo) / (nz * sub)
    pp = (np.arange(nphi * sub) + 0.5) * 2 * np.pi / (nphi * sub)
    Z, PH = np.meshgrid(zz, pp, indexing="ij")
    r = np.sqrt(1 - Z**2)
    w = (r * np.cos(PH))[..., None] * t + (r * np.sin(PH))[..., None] * b + Z[..., None] * axis
    pdf = light.pdf(np.tile(P, (w.size // 3, 1)), w.reshape(-1, 3)).reshape(Z.shape)
    cell = (1 - lo) / (nz * sub) * 2 * np.pi / (nphi * sub)
    expected = pdf.reshape(nz, sub, nphi, sub).sum(axis=(1, 3)) * cell * n
    keep = expected > 20
    # the quadrature's own error is a small fraction of each expected count: allow it (more at
    # a cylinder's silhouette, where its area pdf has integrable 1/cos peaks)
    slack = 0.03 if light.path == "/Cyl" else 0.01
    p_value = chi_square(counts, expected, min_expected=20, low="drop", slack=slack, rescale=True)
    assert p_value > 1e-3, (p_value, keep.sum() - 1)
    assert counts[keep].sum() / expected.sum() > 0.9


def test_point_light_is_delta_with_inverse_square_value():
    light = PointLight("/P", np.array([2.0, 2.0, 2.0]), position=np.array([0.0, 3.0, 0.0]))
    p = np.array([[0.0, 1.0, 0.0]])
    s = light.sample(p, np.zeros((1, 2)))
    assert light.delta and not light.hittable and np.isinf(s.pdf[0])
    assert s.value[0] == pytest.approx([0.5, 0.5, 0.5])
    assert np.allclose(light.power(), 4 * np.pi * 2.0)


def test_power_is_radiance_area_pi():
    rect = LIGHTS[0]
    assert np.allclose(rect.power(), rect.radiance * (1.2 * 0.8) * np.pi)
    sphere = LIGHTS[4]
    assert np.allclose(sphere.power(), 4 * np.pi**2 * 0.36 * np.ones(3))


def test_one_sided_rect_is_invisible_from_behind():
    rect = LIGHTS[0]  # emits along -Y (ex x ey = +Y... emitting side is -(ex x ey))
    n = rect.normal
    behind = rect.centre - 0.5 * n
    t, rad = rect.hit(behind[None, :], n[None, :] * 1.0)
    assert np.isinf(t[0]) and np.all(rad == 0)
    front = rect.centre + 0.5 * n
    t, rad = rect.hit(front[None, :], -n[None, :])
    assert t[0] == pytest.approx(0.5) and np.allclose(rad[0], rect.radiance)
    assert rect.pdf(behind[None, :], n[None, :])[0] == 0.0


def test_rays_see_every_light_they_cross_before_the_surface():
    """Lights are not geometry: a ray through two spheres and a rect reports all three in front
    of tmax, and only those; each once."""
    from usdlightvol.lights.hits import LightHits
    from usdlightvol.lights.sampler import LightSet

    s1 = SphereLight("/S1", np.ones(3), centre=np.array([0.0, 0.0, 2.0]), radius=0.5)
    s2 = SphereLight("/S2", np.ones(3), centre=np.array([0.0, 0.0, 4.0]), radius=0.5)
    rect = AreaLight(
        "/R",
        np.ones(3),
        centre=np.array([0.0, 0.0, 6.0]),
        ex=np.array([0.0, 1.0, 0]),
        ey=np.array([1.0, 0, 0]),
        shape="rect",
    )  # emits along -(ex x ey) = +Z: away from the origin
    rect2 = AreaLight(
        "/R2",
        np.ones(3),
        centre=np.array([0.0, 0.0, 7.0]),
        ex=np.array([1.0, 0, 0]),
        ey=np.array([0.0, 1.0, 0]),
        shape="rect",
    )  # emits along -Z: toward the origin
    hits = LightHits(LightSet([s1, s2, rect, rect2]))
    o = np.zeros((3, 3))
    d = np.array([[0, 0, 1.0], [0, 0, 1.0], [0, 1.0, 0]])
    ray, lid, t, rad = hits.along(o, d, np.array([np.inf, 3.0, np.inf]))
    got = sorted(zip(ray.tolist(), lid.tolist()))
    assert got == [(0, 0), (0, 1), (0, 3), (1, 0)]
    assert np.allclose(sorted(t[ray == 0]), [1.5, 3.5, 7.0])
