"""The command line: help, summary, --json, and one-line errors with non-zero exit codes."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Sdf, UsdLux

from tests.support.scenes import cube, material, new_stage, volume

CLI = [sys.executable, "-m", "usdlightvol.cli"]


def run(*args, cwd=None):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=300)


def here(capsys, *args):
    """The command run by cli.main in this process (what `python -m usdlightvol.cli` calls), as
    the CompletedProcess `run` gives: the error paths without a new interpreter each."""
    code, out, err = _main(capsys, *args)
    return subprocess.CompletedProcess(args, code, out, err)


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


def test_bake_prints_summary_and_json(tmp_path, capsys):
    src = _stage(tmp_path)
    r = run("bake", src, "-o", tmp_path / "out.usda", "--samples", "16")
    assert r.returncode == 0, r.stderr
    for word in ("volume", "voxels", "rays", "wall", "rays/s", "/Vol"):
        assert word in r.stdout
    r = here(capsys, "bake", src, "-o", tmp_path / "out.usda", "--samples", "16", "--json", "-q", "--force")
    data = json.loads(r.stdout)
    assert data["voxels"] == 27 and data["rays"] > 0 and data["volumes"][0]["path"] == "/Vol"
    assert data["volumes"][0]["reason"] == "forced"


def test_missing_file(tmp_path):
    _one_line_error(run("bake", tmp_path / "nope.usda"), "nope.usda", "no such file")


def test_malformed_usda(tmp_path, capsys):
    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\ndef Xform "A" {\n  float x = \n')
    _one_line_error(here(capsys, "bake", bad), "bad.usda")


def test_no_volumes(tmp_path, capsys):
    st = new_stage(str(tmp_path / "e.usda"))
    cube(st, "/Box")
    st.GetRootLayer().Save()
    _one_line_error(here(capsys, "bake", tmp_path / "e.usda"), "e.usda", "LightVolumeAPI")


def test_bad_resolution(tmp_path, capsys):
    src = _stage(tmp_path, resolution=(0, 2, 2))
    before = src.read_bytes()
    _one_line_error(here(capsys, "bake", src), "/Vol", "resolution")
    assert src.read_bytes() == before


def test_unreadable_texture(tmp_path, capsys):
    st = new_stage(str(tmp_path / "t.usda"))
    volume(st, "/Vol", resolution=(2, 2, 2))
    UsdLux.DomeLight.Define(st, "/Sky").CreateTextureFileAttr(Sdf.AssetPath("./sky_missing.hdr"))
    st.GetRootLayer().Save()
    _one_line_error(here(capsys, "bake", tmp_path / "t.usda"), "/Sky", "sky_missing.hdr")


def test_bad_samples(tmp_path, capsys):
    _one_line_error(here(capsys, "bake", _stage(tmp_path), "--samples", "0"), "--samples", "between 1 and", code=2)


def test_unwritable_output_folder(tmp_path, capsys):
    _one_line_error(here(capsys, "bake", _stage(tmp_path), "-o", tmp_path / "no" / "dir" / "o.usda"), "does not exist")


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_info_preview_and_slices_commands(tmp_path, capsys):
    """The commands through the process (bake), then in this one (cli.main: the same code
    without a new interpreter each)."""
    src = _stage(tmp_path)
    out = tmp_path / "lit.usda"
    assert run("bake", src, "-o", out, "--samples", "16", "-q").returncode == 0
    code, stdout, err = _main(capsys, "info", out, "--json", "--no-measure")
    assert code == 0, err
    info = json.loads(stdout)
    assert info["volumes"][0]["voxels"] == 27
    code, stdout, err = _main(capsys, "preview", out, "-o", tmp_path / "shot.png", "--size", "32x24", "--json")
    assert code == 0, err
    assert json.loads(stdout)["output"].endswith("shot.png") and (tmp_path / "shot.png").stat().st_size > 0
    code, stdout, err = _main(capsys, "slices", out, "-o", tmp_path)
    assert code == 0, err
    assert all(Path(p).is_file() for p in stdout.split())


def test_preview_of_unbaked_stage_is_a_clear_error(tmp_path, capsys):
    _one_line_error(here(capsys, "preview", _stage(tmp_path), "-o", tmp_path / "x.png"), "no baked light volumes")
    _one_line_error(here(capsys, "preview", _stage(tmp_path), "-o", tmp_path / "x.png", "--size", "big"), "--size")


# -- exit codes, --json errors, numeric ranges (issue 9) -------------------------------------

from usdlightvol import cli  # noqa: E402


def _main(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_help_documents_every_exit_code(capsys):
    for argv in (["bake", "--help"], ["--help"]):
        with pytest.raises(SystemExit) as e:
            cli.main(argv)
        assert e.value.code == 0
        out = capsys.readouterr().out
        for code in (0, 1, 2, 70, 75, 130, 143):
            assert any(line.strip().startswith(f"{code} ") for line in out.splitlines()), (argv, code)


@pytest.mark.parametrize(
    "option, value, needle",
    [
        ("--samples", "0", "between 1 and 1048576"),
        ("--samples", "-3", "between 1"),
        ("--samples", "1048577", "between 1 and 1048576"),
        ("--samples", "2.5", "expected a whole number"),
        ("--samples", "abc", "expected a whole number"),
        ("--seed", "-1", "between 0 and"),
        ("--threads", "0", "between 1 and 1024"),
        ("--threads", "5000", "between 1 and 1024"),
        ("--max-samples", "0", "between 1 and"),
        ("--target-error", "0", "must be > 0"),
        ("--target-error", "-0.1", "must be > 0"),
        ("--target-error", "nan", "must be finite"),
        ("--target-error", "inf", "must be finite"),
        ("--time-budget", "0", "must be > 0"),
        ("--time-budget", "-5", "must be > 0"),
        ("--time-budget", "1e400", "must be finite"),
        ("--time", "nan", "must be finite"),
        ("--time", "x", "expected a number"),
    ],
)
def test_every_numeric_option_is_range_checked(tmp_path, capsys, option, value, needle):
    src = _stage(tmp_path)
    before = src.read_bytes()
    code, out, err = _main(capsys, "bake", src, option, value)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("usdlightvol: error:") and option in lines[0] and needle in lines[0]
    assert src.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["s.usda"]


@pytest.mark.parametrize(
    "argv, code, needle",
    [
        (["bake", "{missing}"], 1, "no such file"),
        (["bake", "{src}", "--threads", "0"], 2, "--threads"),
        (["bake", "{src}", "-o", "{dir}"], 1, "is a folder"),
        (["bake", "{src}", "-o", "{txt}"], 1, "must be a USD layer"),
        (["bake", "{src}", "--no-such-flag"], 2, "unrecognized arguments"),
        (["info", "{missing}"], 1, "no such file"),
    ],
)
def test_json_errors_are_a_json_object_with_message_and_exit_code(tmp_path, capsys, argv, code, needle):
    names = {"missing": tmp_path / "nope.usda", "src": _stage(tmp_path), "dir": tmp_path, "txt": tmp_path / "o.txt"}
    got, out, err = _main(capsys, *[a.format(**names) for a in argv], "--json")
    assert got == code
    data = json.loads(out)
    assert data["exit_code"] == code and needle in data["error"] and "\n" not in data["error"]
    assert needle in err


def test_wrong_typed_input_is_exit_1_not_an_internal_error(tmp_path, capsys):
    src = tmp_path / "t.usda"
    src.write_text(
        '#usda 1.0\ndef Xform "Vol" (prepend apiSchemas = ["LightVolumeAPI"]) {\n'
        '    string lightVolume:resolution = "444"\n    bool lightVolume:adaptiveResolution = 0\n}\n'
    )
    code, out, err = _main(capsys, "bake", src)
    assert code == 1 and err.strip() == (
        "usdlightvol: error: /Vol: lightVolume:resolution is authored as string; the schema declares int3"
    )


def test_negative_light_is_named_not_no_lights(tmp_path, capsys):
    st = new_stage(str(tmp_path / "n.usda"))
    volume(st, "/Vol", resolution=(1, 1, 1))
    UsdLux.SphereLight.Define(st, "/Lamp").CreateIntensityAttr(-5.0)
    st.GetRootLayer().Save()
    code, out, err = _main(capsys, "bake", tmp_path / "n.usda", "--samples", "1")
    assert code == 1 and "/Lamp: inputs:intensity is negative (-5)" in err and "no lights" not in err


def test_rounded_samples_and_missed_target_are_reported(tmp_path, capsys, caplog):
    src = _stage(tmp_path)
    code, out, err = _main(
        capsys,
        "bake",
        src,
        "-o",
        tmp_path / "o.usda",
        "--samples",
        "9",
        "--target-error",
        "0.01",  # out of reach at 16 samples (worst ~20 %); tighter only makes the cache work longer
        "--max-samples",
        "16",
        "--json",
        "-q",
    )
    assert code == 0
    data = json.loads(out)
    assert data["samples"] == 16
    assert any(w.startswith("samples 9 rounded up to 16") for w in data["warnings"])
    assert any(w.startswith("target error 0.01 not reached in /Vol (27 of 27 voxels") for w in data["warnings"])
    assert any(
        r.levelname == "WARNING" and r.message.startswith("samples 9 rounded up to 16") for r in caplog.records
    )  # printed as "usdlightvol: warning: ..."


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_strict_subdiv_level_and_approximations(tmp_path, capsys):
    """--strict turns a missing reference into an error; without it the bake warns and runs;
    a subdivision cage is reported once as approximated, and --subdiv-level is honoured."""
    from pxr import Usd, UsdGeom

    path = _stage(tmp_path)
    st = Usd.Stage.Open(str(path))
    st.DefinePrim("/Missing").GetReferences().AddReference("does_not_exist.usda")
    UsdGeom.Mesh.Get(st, "/Room").GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)
    st.GetRootLayer().Save()
    strict = here(capsys, "bake", path, "-o", tmp_path / "strict.usda", "--samples", 8, "--strict")
    _one_line_error(strict, "does_not_exist.usda")
    assert not (tmp_path / "strict.usda").exists()
    ok = run("bake", path, "-o", tmp_path / "out.usda", "--samples", 8, "--subdiv-level", 1, "--json")
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout)
    assert any("does_not_exist.usda" in w for w in summary["warnings"])
    assert any("level 1" in a for a in summary["approximations"]), summary["approximations"]
    assert sum("approximated:" in line for line in ok.stderr.splitlines()) == len(summary["approximations"])
    bad = here(capsys, "bake", path, "--subdiv-level", 9)
    assert bad.returncode == 2 and "--subdiv-level" in bad.stderr


def test_slices_with_a_prefix_keep_every_volume(tmp_path, capsys):
    """Two baked volumes and a file prefix: each volume's three pictures under its own name
    (the second volume's once replaced the first's)."""
    st = new_stage(str(tmp_path / "two.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/A", centre=(-1, 0, 0), size=(1.5, 3, 3), resolution=(2, 3, 3))
    volume(st, "/B", centre=(1, 0, 0), size=(1.5, 3, 3), resolution=(2, 3, 3))
    st.GetRootLayer().Save()
    out = tmp_path / "lit.usda"
    assert _main(capsys, "bake", tmp_path / "two.usda", "-o", out, "--samples", "8", "-q")[0] == 0
    code, stdout, err = _main(capsys, "slices", out, "-o", tmp_path / "pics")
    assert code == 0, err
    names = sorted(Path(p).name for p in stdout.split())
    assert names == sorted(f"pics.{v}.{q}.png" for v in ("A", "B") for q in ("L0", "L1dir", "validity"))
    assert all((tmp_path / n).is_file() for n in names)
