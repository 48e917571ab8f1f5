"""Exact checks of dome.py found missing by mutation testing: the `automatic` texture format
from the file's envmap header (a stand-in OpenImageIO reports the header), and DomeMap values
worked out by hand for each layout."""

import sys
import types

import numpy as np
import pytest

from usdlightvol.errors import BakeError
from usdlightvol.lights.dome import DomeMap, resolve_format


class _Input:
    def __init__(self, header):
        self.header, self.closed = header, False

    def spec(self):
        return types.SimpleNamespace(getattribute=lambda name: self.header if name == "envmap" else None)

    def close(self):
        self.closed = True


def _fake_oiio(monkeypatch, opener):
    opened = []

    def open_(path):
        opened.append(path)
        return opener(path)

    monkeypatch.setitem(sys.modules, "OpenImageIO", types.SimpleNamespace(ImageInput=types.SimpleNamespace(open=open_)))
    return opened


@pytest.mark.parametrize("header", ["cube", "CubeFace", "cube-face map"])
def test_a_cube_map_header_is_a_one_line_error(monkeypatch, header):
    opened = _fake_oiio(monkeypatch, lambda path: _Input(header))
    with pytest.raises(BakeError) as err:
        resolve_format("automatic", "/maps/sky.exr", "/World/Dome")
    assert str(err.value) == (
        "/World/Dome: /maps/sky.exr is a cube map (envmap header); only latlong, mirroredBall "
        "and angular domes are supported"
    )
    assert opened == ["/maps/sky.exr"]


@pytest.mark.parametrize("header", ["latlong", "LatLong", None, ""])
def test_other_headers_and_unset_tokens_are_latlong(monkeypatch, header):
    opened = _fake_oiio(monkeypatch, lambda path: _Input(header))
    for token in ("automatic", None, ""):
        assert resolve_format(token, "/maps/sky.exr", "/Dome") == "latlong"
    assert opened == ["/maps/sky.exr"] * 3


@pytest.mark.parametrize("textureformat, cube", [("CubeFace Environment", True), ("LatLong Environment", False)])
def test_the_header_of_a_real_exr(tmp_path, textureformat, cube):
    """OpenImageIO writes and reads OpenEXR's envmap header as `textureformat`."""
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(6, 36, 3, "float")
    spec.attribute("textureformat", textureformat)
    buf = oiio.ImageBuf(spec)
    path = str(tmp_path / "sky.exr")
    assert buf.write(path), buf.geterror()
    if cube:
        with pytest.raises(BakeError, match="is a cube map"):
            resolve_format("automatic", path, "/Dome")
    else:
        assert resolve_format("automatic", path, "/Dome") == "latlong"


def test_unreadable_files_are_latlong(monkeypatch):
    _fake_oiio(monkeypatch, lambda path: None)  # not an image OpenImageIO can open
    assert resolve_format("automatic", "/maps/sky.exr", "/Dome") == "latlong"

    def boom(path):
        raise RuntimeError("no such file")

    _fake_oiio(monkeypatch, boom)
    assert resolve_format("automatic", "/maps/sky.exr", "/Dome") == "latlong"


def test_explicit_layouts_need_no_file(monkeypatch):
    opened = _fake_oiio(monkeypatch, lambda path: _Input("cube"))
    assert [resolve_format(t, "", "/Dome") for t in ("latlong", "angular", "mirroredBall")] == [
        "latlong",
        "angular",
        "mirroredBall",
    ]
    assert opened == []
    with pytest.raises(
        BakeError,
        match=r"^/Dome: inputs:texture:format 'cube' is not supported "
        r"\(use latlong, mirroredBall or angular\)$",
    ):
        resolve_format("cube", "", "/Dome")


def _coded(h, w):
    """Texel (row r, column c) holds (c, r, 1): a lookup tells which texel it read."""
    c, r = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([c, r, np.ones_like(c)], axis=-1)


def test_lookup_at_the_image_edges():
    """Directions whose image point lies on the right or bottom edge (u or v = 1) read the last
    column or row: lat-long -Z from the -X side (longitude -pi) and the -Y pole; the disk
    layouts' -Z (the rim point on the right)."""
    m = DomeMap(_coded(8, 16), "latlong", np.ones(3))
    d = np.array([[-0.0, 0.0, -1.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    assert np.allclose(m.image_coords(d)[:2], [[1.0, 0.5], [0.5, 1.0]])
    assert m.lookup(d)[:, :2].tolist() == [[15.0, 4.0], [8.0, 7.0], [8.0, 0.0]]
    for layout in ("angular", "mirroredBall"):
        disk = DomeMap(_coded(8, 8), layout, np.ones(3))
        assert disk.lookup(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]))[:, :2].tolist() == [[7.0, 4.0], [4.0, 4.0]]


def test_pdf_is_zero_where_the_map_has_no_area():
    """At the lat-long +Y pole (v = 0) the Jacobian 2 pi^2 sin(pi v) is exactly 0: pdf 0, as
    sample reports there.  (At -Y, v = 1, sin(pi) rounds to 1.2e-16, not 0.)"""
    m = DomeMap(np.ones((8, 16, 3)), "latlong", np.ones(3))
    assert m.jacobian(m.image_coords(np.array([[0.0, 1.0, 0.0]]))).tolist() == [0.0]
    assert m.pdf(np.array([[0.0, 1.0, 0.0]])).tolist() == [0.0]
    # the disk layouts' uv outside the inscribed disk map to no direction: jacobian 0
    for layout in ("angular", "mirroredBall"):
        disk = DomeMap(np.ones((8, 8, 3)), layout, np.ones(3))
        assert disk.jacobian(np.array([[0.02, 0.02], [0.98, 0.5]])).tolist()[0] == 0.0


def test_unknown_layout_names_itself():
    with pytest.raises(ValueError, match="^cubeMapVerticalCross$"):
        DomeMap(np.ones((4, 8, 3)), "cubeMapVerticalCross", np.ones(3))


def _latlong_centres(h, w):
    """Directions of the texel centres of an h x w lat-long map (row-major) and 2 pi^2 sin(theta)
    there (theta from +Y: the lat-long Jacobian)."""
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    lon, theta = np.pi - 2 * np.pi * u.ravel(), np.pi * v.ravel()
    d = np.stack([np.sin(theta) * np.sin(lon), np.cos(theta), np.sin(theta) * np.cos(lon)], axis=1)
    return d, 2 * np.pi**2 * np.sin(theta)


@pytest.mark.parametrize("scale", [0.0, 0.01, 5.0])
def test_pdf_at_texel_centres_follows_radiance_times_solid_angle(scale):
    """pdf at a texel centre = (texel . colour) h w / sum(texel . colour x J) (density over the
    Jacobian there); a black map (scale 0) falls back to the Jacobian alone, i.e. the same
    value for every texel: 1 / mean(J)."""
    h, w = 6, 12
    rng = np.random.default_rng(2)
    img = scale * (0.1 + rng.random((h, w, 3)))
    colour = np.array([1.0, -0.5, 0.25])  # only |colour| weighs the texels
    m = DomeMap(img, "latlong", colour)
    assert m.empty == (scale == 0)
    d, jac = _latlong_centres(h, w)
    lum = (img @ np.abs(colour)).ravel()
    if scale == 0:
        expect = np.full(h * w, 1.0 / jac.mean())
    else:
        expect = lum * h * w / np.sum(lum * jac)
    assert np.allclose(m.pdf(d), expect, rtol=1e-9)


def test_disk_layouts_rim_centre_and_jacobian_limits():
    for layout in ("angular", "mirroredBall"):
        m = DomeMap(np.ones((8, 8, 3)), layout, np.ones(3))
        # the left rim point (u = 0, v = 0.5) is on the disk (r = 1): -Z, valid
        d, ok = m.directions(np.array([[0.0, 0.5], [0.5, 0.5]]))
        assert ok.tolist() == [True, True]
        assert np.allclose(d, [[0, 0, -1], [0, 0, 1]], atol=1e-15)
        # -Z maps to the right rim point, +Z to the centre
        assert m.image_coords(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])).tolist() == [[1.0, 0.5], [0.5, 0.5]]
    ball = DomeMap(np.ones((8, 8, 3)), "mirroredBall", np.ones(3))
    assert ball.jacobian(np.array([[0.0, 0.5], [0.5, 0.5]])).tolist() == [16.0, 16.0]
    ang = DomeMap(np.ones((8, 8, 3)), "angular", np.ones(3))
    # at the centre the angular Jacobian 4 pi sin(pi r) / r takes its limit 4 pi^2
    assert ang.jacobian(np.array([[0.5, 0.5]])).tolist() == [4.0 * np.pi**2]
    assert ang.jacobian(np.array([[0.5 + 1e-6, 0.5]]))[0] == pytest.approx(4 * np.pi**2, rel=1e-10)


def test_centre_and_pole_directions_raise_no_warnings():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for layout in ("angular", "mirroredBall"):
            m = DomeMap(np.ones((8, 8, 3)), layout, np.ones(3))
            m.directions(np.array([[0.5, 0.5]]))
            m.image_coords(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]))
            m.jacobian(np.array([[0.5, 0.5]]))


def test_components_a_rounding_error_past_one_are_clipped():
    """A normalised direction can carry a component of 1 + 2^-52; its image point is the
    one of the exact direction, not NaN."""
    big = np.nextafter(1.0, 2.0)
    d = np.array([[0.0, big, 0.0], [0.0, -big, 0.0], [0.0, 0.0, big], [0.0, 0.0, -big]])
    ll = DomeMap(np.ones((8, 16, 3)), "latlong", np.ones(3)).image_coords(d[:2])
    assert ll.tolist() == [[0.5, 0.0], [0.5, 1.0]]
    tilted = np.array([[1e-9, 0.0, big], [1e-9, 0.0, -big]])  # off the axis: rho > 0
    for layout in ("angular", "mirroredBall"):
        m = DomeMap(np.ones((8, 8, 3)), layout, np.ones(3))
        assert m.image_coords(d[2:]).tolist() == [[0.5, 0.5], [1.0, 0.5]]
        assert np.allclose(m.image_coords(tilted), [[0.5, 0.5], [1.0, 0.5]], rtol=0, atol=1e-12)


def test_a_sample_on_the_pole_is_invalid():
    """u = (0, 0) lands on the top edge of the lat-long map (v = 0, the +Y pole), where the
    Jacobian is 0: the sample is returned with pdf 0, as pdf() gives there."""
    m = DomeMap(np.ones((8, 16, 3)), "latlong", np.ones(3))
    uv, _ = m.dist.sample(np.array([[0.0, 0.0]]))
    assert uv.tolist() == [[0.0, 0.0]]
    d, pdf = m.sample(np.array([[0.0, 0.0], [0.5, 0.5]]))
    assert pdf[0] == 0.0 and pdf[1] > 0 and np.allclose(d[0], [0, 1, 0])
