"""A DomeLight's texels that are not a radiance (negative, NaN, Inf) are read as black with a
warning naming the prim, the file and the count; never baked as negative light or dropped
silently (issue 22, item 7)."""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import UsdLux

import usdlightvol
from tests.support.scenes import new_stage, volume


def _texture(path, image):
    h, w, _ = image.shape
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, 3, "float"))
    out.write_image(image.astype(np.float32))
    out.close()


def _sky_stage(folder, image):
    _texture(folder / "sky.exr", image)
    st = new_stage(str(folder / "s.usda"))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    UsdLux.DomeLight.Define(st, "/World/Sky").CreateTextureFileAttr("sky.exr")
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "s.usda"


@pytest.mark.parametrize(
    "value, words", [(-1.0, "128 negative"), (np.nan, "128 NaN or Inf"), (np.inf, "128 NaN or Inf")]
)
def test_a_texture_of_no_radiance_bakes_black_with_a_warning(tmp_path, value, words):
    src = _sky_stage(tmp_path, np.full((8, 16, 3), value))
    result = usdlightvol.bake(str(src), samples=8)
    assert np.all(np.asarray(result.volumes[0].mean_L0) == 0.0)  # not negative, not NaN
    (msg,) = [w for w in result.warnings if "sky.exr" in w]
    assert msg.startswith("/World/Sky: sky.exr: " + words) and "of 128" in msg and "the light is black" in msg


def test_some_bad_texels_are_counted_and_the_rest_still_lights(tmp_path):
    image = np.ones((8, 16, 3))
    image[0, :3] = np.nan
    image[1, 0] = -2.0
    src = _sky_stage(tmp_path, image)
    result = usdlightvol.bake(str(src), samples=64)
    (msg,) = [w for w in result.warnings if "sky.exr" in w]
    assert "3 NaN or Inf and 1 negative texel(s) of 128" in msg and "read as black" in msg
    mean = np.asarray(result.volumes[0].mean_L0)
    # a white sky of radiance 1 gives E/pi = 1; four black texels near the top take a little away
    assert np.all(mean > 0.9) and np.all(mean < 1.0)
