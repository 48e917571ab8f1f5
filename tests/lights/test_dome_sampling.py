"""The dome's importance distribution (dome.DomeMap): layouts, chi-square of the sampled texels
against the distribution, pdf over the sphere, textureFormat, poleAxis and the transform."""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux

from tests.support.scenes import new_stage
from tests.support.stats import chi_square
from usdlightvol.errors import BakeError
from usdlightvol.lights.dome import DomeMap, resolve_format
from usdlightvol.numeric import sampling
from usdlightvol.scene.scene import read_scene

LAYOUTS = ["latlong", "angular", "mirroredBall"]


def _image(layout, seed=0):
    rng = np.random.default_rng(seed)
    h, w = (16, 32) if layout == "latlong" else (24, 24)
    img = rng.random((h, w, 3)) ** 4
    img[3, 5] = 40.0  # a "sun" texel
    return img


@pytest.mark.parametrize("layout", LAYOUTS)
def test_directions_and_image_coords_are_inverse(layout):
    m = DomeMap(_image(layout), layout, np.ones(3))
    uv = np.random.default_rng(1).random((5000, 2))
    d, ok = m.directions(uv)
    assert np.allclose(np.linalg.norm(d[ok], axis=1), 1.0)
    assert np.allclose(m.image_coords(d[ok]), uv[ok], atol=1e-9)
    if layout != "latlong":
        assert ok.mean() == pytest.approx(np.pi / 4, abs=0.02)  # the inscribed disk


@pytest.mark.parametrize("layout", LAYOUTS)
def test_texel_counts_chi_square(layout):
    """Samples per texel against the distribution's texel probabilities: weight ~ (texel .
    colour) x Jacobian at the texel centre."""
    colour = np.array([1.0, 0.5, 0.25])
    img = _image(layout)
    m = DomeMap(img, layout, colour)
    n = 400_000
    d, pdf = m.sample(np.random.default_rng(2).random((n, 2)))
    uv = m.dist.sample(np.random.default_rng(2).random((n, 2)))[0]
    h, w = img.shape[:2]
    x = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    y = np.clip((uv[:, 1] * h).astype(int), 0, h - 1)
    counts = np.bincount(y * w + x, minlength=h * w).astype(float)
    uc, vc = np.meshgrid((np.arange(w) + 0.5) / w, (np.arange(h) + 0.5) / h)
    weight = (img @ colour) * m.jacobian(np.stack([uc.ravel(), vc.ravel()], 1)).reshape(h, w)
    expected = (weight / weight.sum()).ravel() * n
    keep = expected > 10
    assert counts[~keep].sum() < 1e-3 * n
    assert chi_square(counts, expected, min_expected=10, low="drop") > 1e-3
    # the sampled directions' pdf is the one pdf() reports
    good = pdf > 0  # (a direction on a texel edge may round to its neighbour)
    assert np.isclose(m.pdf(d[good]), pdf[good], rtol=1e-9).mean() > 0.999


@pytest.mark.parametrize("layout", LAYOUTS)
def test_pdf_integrates_to_one(layout):
    m = DomeMap(_image(layout), layout, np.ones(3))
    n = 1 << 20
    w = sampling.uniform_sphere(sampling.sobol_table(n, 2, 3))
    integral = m.pdf(w).mean() * 4 * np.pi
    # disk layouts lose the part of rim texels outside the disk (see dome.py): a few percent at 24 px
    _, pdf = m.sample(np.random.default_rng(4).random((200_000, 2)))
    valid = (pdf > 0).mean()
    assert integral == pytest.approx(valid, abs=0.01)
    assert valid == 1.0 if layout == "latlong" else valid > 0.9


@pytest.mark.parametrize("layout", LAYOUTS)
def test_mean_radiance_matches_the_sphere_integral(layout):
    """The image's mean over the sphere from texel centres x Jacobian, against uniform
    directions looked up in it."""
    img = _image(layout, seed=5)
    img[3, 5] = 1.0
    m = DomeMap(img, layout, np.ones(3))
    w = sampling.uniform_sphere(sampling.sobol_table(1 << 19, 2, 9))
    assert np.allclose(m.mean, m.lookup(w).mean(axis=0), rtol=0.03)


def test_latlong_orientation_is_the_documented_one():
    m = DomeMap(np.ones((8, 16, 3)), "latlong", np.ones(3))
    d, _ = m.directions(np.array([[0.5, 0.0], [0.5, 0.5], [0.25, 0.5], [0.0, 0.5]]))
    assert np.allclose(d, [[0, 1, 0], [0, 0, 1], [1, 0, 0], [0, 0, -1]], atol=1e-12)


def test_disk_layouts_centre_and_rim():
    for layout, rim in (("angular", [0, 0, -1]), ("mirroredBall", [0, 0, -1])):
        m = DomeMap(np.ones((8, 8, 3)), layout, np.ones(3))
        d, _ = m.directions(np.array([[0.5, 0.5], [1.0 - 1e-12, 0.5], [0.5, 1e-12]]))
        assert np.allclose(d[0], [0, 0, 1])
        assert np.allclose(d[1], rim, atol=1e-5)
        assert np.allclose(d[2], rim, atol=1e-5)
    # halfway out: angular is 90 degrees from +Z, the mirror ball only 60 (r = sin(angle / 2))
    ang = DomeMap(np.ones((8, 8, 3)), "angular", np.ones(3)).directions(np.array([[0.75, 0.5]]))[0][0]
    ball = DomeMap(np.ones((8, 8, 3)), "mirroredBall", np.ones(3)).directions(np.array([[0.75, 0.5]]))[0][0]
    assert np.allclose(ang, [1, 0, 0], atol=1e-12)
    assert np.degrees(np.arccos(ball[2])) == pytest.approx(60.0)


def _write(path, img):
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.FLOAT))
    out.write_image(img.astype(np.float32))
    out.close()


def test_texture_format_tokens(tmp_path):
    img = np.ones((8, 16, 3))
    _write(tmp_path / "sky.exr", img)
    assert resolve_format("automatic", str(tmp_path / "sky.exr"), "/Dome") == "latlong"
    assert resolve_format("angular", "", "/Dome") == "angular"
    with pytest.raises(BakeError, match="/Dome.*cubeMapVerticalCross"):
        resolve_format("cubeMapVerticalCross", "", "/Dome")
    st = new_stage(str(tmp_path / "s.usda"))
    dome = UsdLux.DomeLight.Define(st, "/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
    dome.CreateTextureFormatAttr("cubeMapVerticalCross")
    with pytest.raises(BakeError, match="/Dome"):
        read_scene(st)
    dome.CreateTextureFormatAttr("mirroredBall")
    assert read_scene(st).dome[0].layout == "mirroredBall"


def _pole_texture(h=32, w=64):
    img = np.full((h, w, 3), 0.01)
    img[:2] = 10.0  # bright around the texture's +Y pole
    return img


def test_dome_transform_and_pole_axis(tmp_path):
    _write(tmp_path / "pole.exr", _pole_texture())
    st = new_stage(str(tmp_path / "s.usda"))
    dome = UsdLux.DomeLight.Define(st, "/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath("./pole.exr"))
    UsdGeom.XformCommonAPI(dome).SetRotate(Gf.Vec3f(90, 0, 0))  # +Y -> +Z
    light = read_scene(st).dome[0]
    up, z = np.array([[0, 1.0, 0]]), np.array([[0, 0, 1.0]])
    assert light.radiance_along(z)[0, 0] == pytest.approx(10.0)
    assert light.radiance_along(up)[0, 0] == pytest.approx(0.01)
    # importance sampling follows the transform: the bright cap (11.25 degrees, ~91% of the
    # power; 1% of the sphere) around world +Z gets ~91% of the samples
    s = light.sample(np.zeros((20000, 3)), np.random.default_rng(0).random((20000, 2)))
    cap = 2 * np.pi * (1 - np.cos(np.radians(11.25)))
    share = 10 * cap / (10 * cap + 0.01 * (4 * np.pi - cap))
    assert (s.wi[:, 2] > np.cos(np.radians(11.3))).mean() == pytest.approx(share, abs=0.01)
    # DomeLight_1 poleAxis Z: the texture's pole is the world's +Z (no rotation needed)
    st2 = new_stage(str(tmp_path / "s2.usda"))
    d1 = UsdLux.DomeLight_1.Define(st2, "/Dome")
    d1.CreateTextureFileAttr(Sdf.AssetPath("./pole.exr"))
    d1.CreatePoleAxisAttr("Z")
    light2 = read_scene(st2).dome[0]
    assert light2.radiance_along(z)[0, 0] == pytest.approx(10.0)
    assert light2.radiance_along(up)[0, 0] == pytest.approx(0.01)
