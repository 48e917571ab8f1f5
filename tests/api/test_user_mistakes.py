"""User mistakes are one-line errors with exit 1, never "internal error" (exit 70): a symbolic
link loop, names that are not UTF-8, a truncated .vdb, a bogus scheduler, an empty path; and
messages name what is wrong in plain numbers (issue 22, items 9 and 12)."""

import os
import shutil
from pathlib import Path

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli


def _src(folder: Path, name: str = "s.usda", light=None) -> Path:
    st = new_stage(str(folder / name))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    if light is not None:
        light(st)
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / name


def _one_line_error(capsys, *args) -> str:
    rc = cli.main([os.fsdecode(a) if isinstance(a, bytes) else str(a) for a in args])
    err = capsys.readouterr().err.strip()
    assert rc == cli.EXIT_ERROR, err
    assert len(err.splitlines()) == 1 and "internal error" not in err and "Traceback" not in err
    return err


def test_output_onto_a_symlink_loop(tmp_path, capsys):
    src = _src(tmp_path)
    os.symlink("loop.usda", tmp_path / "loop.usda")
    err = _one_line_error(capsys, "bake", src, "-o", tmp_path / "loop.usda", "--samples", "8", "-q")
    assert err.endswith("loop.usda: the output is a loop of symbolic links")
    err = _one_line_error(capsys, "preview", src, "-o", tmp_path / "loop.usda")
    assert "loop of symbolic links" in err


@pytest.mark.parametrize("where", ["output", "folder"])
def test_names_that_are_not_utf8(tmp_path, capsys, where):
    src = _src(tmp_path)
    if where == "output":
        bad = os.fsdecode(bytes(tmp_path) + b"/bad\xff.usda")
        err = _one_line_error(capsys, "bake", src, "-o", bad, "--samples", "8", "-q")
        assert "bad\\xff.usda: the output path is not valid UTF-8" in err
    else:
        folder = os.fsdecode(bytes(tmp_path) + b"/dir\xfe")
        os.mkdir(folder)
        shutil.copy(src, os.path.join(folder, "s.usda"))
        err = _one_line_error(capsys, "bake", os.path.join(folder, "s.usda"), "--samples", "8", "-q")
        assert "dir\\xfe/s.usda: the stage path is not valid UTF-8" in err
    with pytest.raises(usdlightvol.BakeError, match="not valid UTF-8"):  # the API says the same
        usdlightvol.bake(str(src), output=os.fsdecode(bytes(tmp_path) + b"/x\xff.usda"), samples=8)


def test_pack_of_a_truncated_vdb(tmp_path, capsys):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=8)
    vdb = tmp_path / "s.World_Vol.vdb"
    vdb.write_bytes(vdb.read_bytes()[:600])
    err = _one_line_error(capsys, "pack", src)
    assert f"{vdb}: not a readable OpenVDB file" in err


def test_a_bogus_scheduler(tmp_path, capsys):
    src = _src(tmp_path)
    err = _one_line_error(capsys, "bake", src, "--scheduler", "bogus://x", "--samples", "8", "-o", tmp_path / "o.usda")
    assert "scheduler 'bogus://x': not a scheduler address" in err and "tcp://HOST:PORT or local:N" in err


def test_an_empty_stage_path(capsys):
    assert _one_line_error(capsys, "bake", "").endswith("error: the stage path is empty")


def test_a_huge_voxels_per_meter_is_said_in_short_numbers(tmp_path, capsys):
    src = _src(tmp_path)
    layer = Sdf.Layer.FindOrOpen(str(src))
    from pxr import Usd

    st = Usd.Stage.Open(layer)
    prim = st.GetPrimAtPath("/World/Vol")
    prim.CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(True)
    prim.CreateAttribute("lightVolume:voxelsPerMeter", Sdf.ValueTypeNames.Float).Set(1e30)
    layer.Save()
    err = _one_line_error(capsys, "bake", src, "--samples", "8", "-q")
    assert "resolution 3e+30 x 3e+30 x 3e+30 from lightVolume:voxelsPerMeter = 1e+30 over its 3 x 3 x 3 m" in err
    assert "is 2.7e+91 voxels (about 6.48e+84 GB to bake), over the limit of 64,000,000" in err
    assert max(len(word) for word in err.split()) < 40  # no 85-digit numbers


def test_a_stage_in_centimetres_that_says_metres_is_named_as_such(tmp_path, capsys):
    """Issue 24, item 5 (the car kit: metersPerUnit 1, geometry in centimetres): the refusal
    names the prim, voxelsPerMeter, the volume's size in metres, the exact limit and the units."""
    src = _src(tmp_path, "cm.usda", lambda st: None)
    layer = Sdf.Layer.FindOrOpen(str(src))
    st = Usd.Stage.Open(layer)
    vol = UsdGeom.Xformable(st.GetPrimAtPath("/World/Vol"))
    vol.ClearXformOpOrder()
    vol.AddScaleOp().Set(Gf.Vec3f(706.0, 706.0, 1456.0))  # a car in centimetres
    st.GetPrimAtPath("/World/Vol").CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(True)
    layer.Save()
    err = _one_line_error(capsys, "bake", src, "--samples", "8", "-q")
    assert err.startswith("usdlightvol: error: /World/Vol: resolution ") and "lightVolume:voxelsPerMeter = " in err
    assert "over its 706 x 706 x 1.46e+03 m" in err and "over the limit of 64,000,000" in err
    assert "metersPerUnit = 1 says (centimetres: 0.01" in err


def test_a_fixed_resolution_over_the_limit_names_the_attribute_and_the_exact_limit(tmp_path, capsys):
    src = _src(tmp_path, "big.usda", lambda st: None)
    layer = Sdf.Layer.FindOrOpen(str(src))
    st = Usd.Stage.Open(layer)
    st.GetPrimAtPath("/World/Vol").GetAttribute("lightVolume:resolution").Set(Gf.Vec3i(500, 500, 500))
    layer.Save()
    err = _one_line_error(capsys, "bake", src, "--samples", "8", "-q")
    want = "/World/Vol: lightVolume:resolution 500 x 500 x 500 is 1.25e+08 voxels (about 30 GB to bake)"
    assert err == f"usdlightvol: error: {want}, over the limit of 64,000,000"


def test_a_negative_light_size_is_warned_and_its_magnitude_used(tmp_path):
    a = _src(tmp_path, "a.usda", lambda st: UsdLux.SphereLight.Define(st, "/World/L").CreateRadiusAttr(-0.2))
    b = _src(tmp_path, "b.usda", lambda st: UsdLux.SphereLight.Define(st, "/World/L").CreateRadiusAttr(0.2))
    ra, rb = usdlightvol.bake(str(a), samples=16), usdlightvol.bake(str(b), samples=16)
    assert "/World/L: inputs:radius is negative (-0.2); its magnitude 0.2 is used" in ra.warnings
    assert ra.volumes[0].mean_L0 == rb.volumes[0].mean_L0
