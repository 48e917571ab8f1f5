"""A volume traced black where the user would not expect it is a warning naming the prim and what
to do, in the result, the summary and --json (issue 24, item 3: a one-voxel volume inside an
elephant baked L0 = 0 with "est. error 0.00%" and exit 0, silently)."""

import json

from pxr import UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, place, volume
from usdlightvol import cli


def _stage(folder, inside=False, lamp=True, sealed=False):
    st = new_stage(str(folder / "s.usda"))
    grey = material(st, "/World/M", (0.5,) * 3)
    cube(st, "/World/Room", size=6.0, inward=True, mat=grey)
    if inside:
        cube(st, "/World/Statue", size=1.0, mat=grey)  # closed, outward: the volume is in it
    if sealed:
        cube(st, "/World/Box", centre=(1.5, 0, 0), size=1.4, mat=grey)  # a closed box ...
        cube(st, "/World/BoxInside", centre=(1.5, 0, 0), size=1.3, inward=True, mat=grey)  # ... hollow
    if lamp:
        place(UsdLux.SphereLight.Define(st, "/World/Lamp"), (-2.0, 2.0, 0.0)).GetPrim().GetAttribute(
            "inputs:radius"
        ).Set(0.1)
    centre = (1.5, 0, 0) if sealed else (0, 0, 0)
    volume(st, "/World/Vol", centre=centre, size=(0.6, 0.6, 0.6), resolution=(1, 1, 1) if inside else (2, 2, 2))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "s.usda"


def test_a_volume_entirely_inside_geometry_is_named(tmp_path, capsys):
    src = _stage(tmp_path, inside=True)
    result = usdlightvol.bake(str(src), samples=8)
    (msg,) = [w for w in result.warnings if "inside geometry" in w]
    assert msg.startswith("/World/Vol: all 1 voxel are inside geometry, so the volume is black; move it out")
    rc = cli.main(["bake", str(src), "--samples", "8", "--force", "--json", "-q"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and any("/World/Vol: all 1 voxel are inside geometry" in w for w in out["warnings"])


def test_a_volume_no_light_reaches_is_named_and_a_lit_one_is_not(tmp_path):
    dark = usdlightvol.bake(str(_stage(tmp_path / "a", sealed=True)), samples=8)
    assert any(w.startswith("/World/Vol: no light reaches any of its 8 voxels") for w in dark.warnings)
    lit = usdlightvol.bake(str(_stage(tmp_path / "b")), samples=8)
    assert not [w for w in lit.warnings if "the volume is black" in w]
    unlit = usdlightvol.bake(str(_stage(tmp_path / "c", lamp=False)), samples=8)  # no light at all: as asked
    assert not [w for w in unlit.warnings if "the volume is black" in w]
