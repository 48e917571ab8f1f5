"""Light too bright for the stored float32 values is an error naming the volume and the light,
never an inf written with exit 0 (issue 22, item 6)."""

from pxr import UsdLux

from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli


def test_an_overflowing_light_is_an_error_naming_the_volume_and_the_light(tmp_path, capsys):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (0, 0, 0)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    sun = UsdLux.SphereLight.Define(st, "/World/Sun")
    sun.CreateRadiusAttr(0.2)
    sun.CreateExposureAttr(200.0)
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    before = sorted(p.name for p in tmp_path.iterdir()), (tmp_path / "s.usda").read_bytes()
    rc = cli.main(["bake", str(tmp_path / "s.usda"), "--samples", "8", "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == cli.EXIT_ERROR and "Traceback" not in err and len(err.splitlines()) == 1
    assert "/World/Vol: the baked light reaches" in err and "beyond the float32 range" in err
    assert "/World/Sun (intensity 1, exposure 200) is far too bright" in err
    assert (sorted(p.name for p in tmp_path.iterdir()), (tmp_path / "s.usda").read_bytes()) == before
