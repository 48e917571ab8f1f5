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


def _rect_stage(folder, image):
    """A 1 m RectLight of radiance 1 (normalize off) 1 m above a one-voxel volume, textured."""
    st = new_stage(str(folder / "r.usda"))
    volume(st, "/World/Vol", size=(0.2, 0.2, 0.2), resolution=(1, 1, 1))
    rect = UsdLux.RectLight.Define(st, "/World/Panel")
    rect.CreateWidthAttr(1.0)
    rect.CreateHeightAttr(1.0)
    rect.AddTranslateOp().Set((0.0, 0.0, 1.0))  # emits along its -Z: down onto the volume
    if image is not None:
        _texture(folder / "panel.exr", image)
        rect.CreateTextureFileAttr("panel.exr")
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "r.usda"


def test_a_rect_light_texture_is_read_checked_and_averaged(tmp_path):
    """RectLight inputs:texture:file scales the radiance by its mean colour (the power it
    emits), with the approximation named; bad texels are black with the file and count named."""
    plain = usdlightvol.bake(str(_rect_stage(tmp_path / "a", None)), samples=64, seed=3)
    image = np.zeros((4, 4, 3))
    image[..., 0] = 1.0  # red half of its texels at 1 and half at 3: mean (2, 0, 0.5)
    image[2:, :, 0] = 3.0
    image[..., 2] = 0.5
    textured = usdlightvol.bake(str(_rect_stage(tmp_path / "b", image)), samples=64, seed=3)
    ratio = np.asarray(textured.volumes[0].mean_L0) / np.asarray(plain.volumes[0].mean_L0)
    assert np.allclose(ratio, (2.0, 0.0, 0.5), rtol=1e-6)
    assert any("RectLight texture read as the mean colour" in a for a in textured.approximations)
    image[0, 0] = (np.nan, 1.0, 1.0)
    image[0, 1, 1] = -4.0
    bad = usdlightvol.bake(str(_rect_stage(tmp_path / "c", image)), samples=64, seed=3)
    (msg,) = [w for w in bad.warnings if "panel.exr" in w]
    assert msg.startswith("/World/Panel: panel.exr: 1 NaN or Inf and 1 negative texel(s) of 16")
    assert np.all(np.isfinite(bad.volumes[0].mean_L0)) and np.all(np.asarray(bad.volumes[0].mean_L0) >= 0)
