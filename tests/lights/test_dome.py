"""DomeLight lat-long textures: radiance for known directions, against texels worked out by hand
from the UsdLux / OpenEXR lat-long convention (usdLux/schema.usda, DomeLight and DomeLight_1):

    pixel x is longitude, +pi at the left edge to -pi at the right; pixel y is latitude, +pi/2 at
    the top row to -pi/2 at the bottom.  With the pole on +Y: latitude +pi/2 is +Y, latitude 0
    longitude 0 is +Z, latitude 0 longitude +pi/2 is +X.  With the pole on +Z (poleAxis "Z", or
    "scene" on a Z-up stage): latitude +pi/2 is +Z, and latitude 0 longitude 0 is -Y.

The test texture is 12 x 6, so each texel spans 30 degrees of longitude and of latitude: texel
column c covers longitudes (180 - 30 c) .. (150 - 30 c) degrees, row r latitudes (90 - 30 r) ..
(60 - 30 r).  The directions below sit at texel centres, far from any texel edge.
"""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux

from tests.support.scenes import new_stage
from usdlightvol.lights.dome import DomeLight
from usdlightvol.scene.scene import read_scene

W, H = 12, 6
INTENSITY = 2.0

# (latitude deg, longitude deg) -> (column, row), each worked out from the texel ranges above
HAND = [
    ((15.0, 15.0), (5, 2)),  # just above the horizon, just past lon 0 toward +X
    ((-15.0, 105.0), (2, 3)),  # below the horizon, beyond +X (lon 90)
    ((45.0, -165.0), (11, 1)),  # high, near lon -180 (the right edge)
    ((-75.0, 165.0), (0, 5)),  # near the bottom pole, near lon +180 (the left edge)
    ((75.0, -45.0), (7, 0)),  # near the top pole, toward -X
]


def _write_texture(path):
    """Texel (row r, column c) holds (c + 1, (r + 1)^2, 7): every texel tells where it is (and the
    rows are not symmetric about the equator, for the mean)."""
    c, r = np.meshgrid(np.arange(W), np.arange(H))
    img = np.stack([c + 1.0, (r + 1.0) ** 2, np.full(c.shape, 7.0)], axis=-1).astype(np.float32)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(W, H, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()


def _y_up(lat, lon):
    """Unit direction of (latitude, longitude) in degrees in the +Y-pole frame of the spec."""
    la, lo = np.radians(lat), np.radians(lon)
    return np.array([np.cos(la) * np.sin(lo), np.sin(la), np.cos(la) * np.cos(lo)])


def _z_up(lat, lon):
    """Same in the +Z-pole frame: pole +Z, (lat 0, lon 0) = -Y, and right-handed, so lon +90 = +X."""
    x, y, z = _y_up(lat, lon)
    return np.array([x, -z, y])


def _dome(tmp_path, cls=UsdLux.DomeLight, up="Y", pole=None, rotate=None):
    _write_texture(tmp_path / "sky.exr")
    st = new_stage(str(tmp_path / "s.usda"), up=up)
    dome = cls.Define(st, "/Dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath("./sky.exr"))
    dome.CreateIntensityAttr(INTENSITY)
    if pole is not None:
        dome.CreatePoleAxisAttr(pole)
    if rotate is not None:
        UsdGeom.Xformable(dome).AddRotateXYZOp().Set(Gf.Vec3f(*rotate))
    lights = read_scene(st).lights
    assert len(lights) == 1 and isinstance(lights[0], DomeLight)
    return st, lights[0]


def _expected(cells):
    return np.array([[c + 1.0, (r + 1.0) ** 2, 7.0] for c, r in cells]) * INTENSITY


def _check(light, dirs):
    got = light.radiance_along(np.array(dirs))
    assert np.array_equal(got, _expected([cell for _, cell in HAND]))


def test_y_pole_reads_the_texels_worked_out_by_hand(tmp_path):
    _, light = _dome(tmp_path)
    _check(light, [_y_up(*ll) for ll, _ in HAND])
    # near the axes +Z (lon 0: the edge of columns 5|6), +X (lon 90: 2|3), -X (lon -90: 8|9) and
    # -Z (lon 180: the seam 0|11), nudged off the edges by 0.6 degrees
    d = np.array([[0.01, 0.2, 1.0], [1.0, -0.2, -0.01], [-1.0, 0.2, 0.01], [0.01, -0.2, -1.0]])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = light.radiance_along(d) / INTENSITY
    assert got[:, 0].tolist() == [6.0, 3.0, 9.0, 1.0]  # columns 5, 2, 8, 0 (+1)
    assert got[:, 1].tolist() == [9.0, 16.0, 9.0, 16.0]  # rows 2, 3, 2, 3 ((+1)^2)


@pytest.mark.parametrize("cls,up,pole", [(UsdLux.DomeLight_1, "Y", "Z"), (UsdLux.DomeLight_1, "Z", "scene")])
def test_z_pole_turns_the_map_to_z_up(tmp_path, cls, up, pole):
    _, light = _dome(tmp_path, cls, up, pole)
    _check(light, [_z_up(*ll) for ll, _ in HAND])
    top = light.radiance_along(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])) / INTENSITY
    assert top[:, 1].tolist() == [1.0, 36.0]  # +Z is the top row, -Z the bottom one


def test_y_pole_of_domelight_1_on_a_y_up_stage(tmp_path):
    _, light = _dome(tmp_path, UsdLux.DomeLight_1, "Y", "scene")
    _check(light, [_y_up(*ll) for ll, _ in HAND])


@pytest.mark.parametrize("pole", ["Y", "Z"])
def test_the_domes_transform_turns_the_map(tmp_path, pole):
    """rotateXYZ (30, 90, -20) on the dome: a direction fixed in the dome's (pole-aligned) frame,
    taken to the world by the dome's USD transform, still reads the same texel."""
    st, light = _dome(tmp_path, UsdLux.DomeLight_1, "Y", pole, rotate=(30.0, 90.0, -20.0))
    m = UsdGeom.Xformable(st.GetPrimAtPath("/Dome")).ComputeLocalToWorldTransform(0)
    frame = _y_up if pole == "Y" else _z_up
    dirs = [np.array(m.TransformDir(Gf.Vec3d(*frame(*ll)))) for ll, _ in HAND]
    _check(light, dirs)


def test_mean_radiance_weights_rows_by_their_solid_angle(tmp_path):
    _, light = _dome(tmp_path)
    top = np.radians(90.0 - 30.0 * np.arange(H))
    share = (np.sin(top) - np.sin(top - np.radians(30.0))) / 2.0  # solid angle of each row / 4 pi
    expect = INTENSITY * np.array([(W + 1) / 2.0, np.sum(share * (np.arange(H) + 1.0) ** 2), 7.0])
    assert light.mean_radiance() == pytest.approx(expect, rel=1e-6)
