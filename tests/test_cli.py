"""The command line: help, summary, --json, and one-line errors with non-zero exit codes."""
import json
import subprocess
import sys
from pathlib import Path

from pxr import Sdf, UsdLux

from scenes import cube, material, new_stage, volume

CLI = [sys.executable, "-m", "usdlightvol.cli"]


def run(*args, cwd=None):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=300)


def _stage(tmp_path, **kw):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/Vol", size=(3, 3, 3), resolution=kw.get("resolution", (3, 3, 3)))
    st.GetRootLayer().Save()
    return tmp_path / "s.usda"


def _one_line_error(r, *needles, code=1):
    assert r.returncode == code, r.stderr
    assert "Traceback" not in r.stderr
    lines = [l for l in r.stderr.splitlines() if l.startswith("usdlightvol: error:")]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_help_teaches():
    r = run("bake", "--help")
    assert r.returncode == 0
    for word in ("--samples", "--seed", "-o", "L0 + dot(L1, n)", "exit codes", "examples"):
        assert word in r.stdout


def test_bake_prints_summary_and_json(tmp_path):
    src = _stage(tmp_path)
    r = run("bake", src, "-o", tmp_path / "out.usda", "--samples", "16")
    assert r.returncode == 0, r.stderr
    for word in ("volume", "voxels", "rays", "wall", "rays/s", "/Vol"):
        assert word in r.stdout
    r = run("bake", src, "-o", tmp_path / "out.usda", "--samples", "16", "--json", "-q")
    data = json.loads(r.stdout)
    assert data["voxels"] == 27 and data["rays"] > 0 and data["volumes"][0]["path"] == "/Vol"


def test_missing_file(tmp_path):
    _one_line_error(run("bake", tmp_path / "nope.usda"), "nope.usda", "no such file")


def test_malformed_usda(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Xform \"A\" {\n  float x = \n")
    _one_line_error(run("bake", bad), "bad.usda")


def test_no_volumes(tmp_path):
    st = new_stage(str(tmp_path / "e.usda"))
    cube(st, "/Box")
    st.GetRootLayer().Save()
    _one_line_error(run("bake", tmp_path / "e.usda"), "e.usda", "LightVolumeAPI")


def test_bad_resolution(tmp_path):
    src = _stage(tmp_path, resolution=(0, 2, 2))
    before = src.read_bytes()
    _one_line_error(run("bake", src), "/Vol", "resolution")
    assert src.read_bytes() == before


def test_unreadable_texture(tmp_path):
    st = new_stage(str(tmp_path / "t.usda"))
    volume(st, "/Vol", resolution=(2, 2, 2))
    UsdLux.DomeLight.Define(st, "/Sky").CreateTextureFileAttr(Sdf.AssetPath("./sky_missing.hdr"))
    st.GetRootLayer().Save()
    _one_line_error(run("bake", tmp_path / "t.usda"), "/Sky", "sky_missing.hdr")


def test_bad_samples(tmp_path):
    _one_line_error(run("bake", _stage(tmp_path), "--samples", "0"), "--samples", "between 1 and", code=2)


def test_unwritable_output_folder(tmp_path):
    _one_line_error(run("bake", _stage(tmp_path), "-o", tmp_path / "no" / "dir" / "o.usda"), "does not exist")


def test_info_preview_and_slices_commands(tmp_path):
    src = _stage(tmp_path)
    out = tmp_path / "lit.usda"
    assert run("bake", src, "-o", out, "--samples", "16", "-q").returncode == 0
    r = run("info", out, "--json", "--no-measure")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["volumes"][0]["voxels"] == 27
    r = run("preview", out, "-o", tmp_path / "shot.png", "--size", "32x24", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["output"].endswith("shot.png") and (tmp_path / "shot.png").stat().st_size > 0
    r = run("slices", out, "-o", tmp_path)
    assert r.returncode == 0, r.stderr
    assert all(Path(p).is_file() for p in r.stdout.split())


def test_preview_of_unbaked_stage_is_a_clear_error(tmp_path):
    _one_line_error(run("preview", _stage(tmp_path), "-o", tmp_path / "x.png"), "no baked light volumes")
    _one_line_error(run("preview", _stage(tmp_path), "-o", tmp_path / "x.png", "--size", "big"), "--size")
