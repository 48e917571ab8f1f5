"""Nothing lost, ever: the bake touches only its own outputs, keeps file modes, refuses what
it cannot write before any work, bakes live in-memory stages, and locks its output."""

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdUtils

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeBusy, BakeError
from usdlightvol.usd import schema
from usdlightvol.usd.writeback import output_lock

CLI = [sys.executable, "-m", "usdlightvol.cli"]


def _scene(stage, resolution=(2, 2, 2)):
    cube(stage, "/World/Room", size=4.0, inward=True, mat=material(stage, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(stage, "/World/Vol", size=(3, 3, 3), resolution=resolution)
    stage.SetDefaultPrim(stage.GetPrimAtPath("/World"))
    return stage


def _src(folder: Path, name: str = "s.usda", resolution=(2, 2, 2)) -> Path:
    st = _scene(new_stage(str(folder / name)), resolution)
    st.GetRootLayer().Save()
    return folder / name


def _tree(folder: Path) -> dict:
    """Every path under folder -> (kind, bytes or None, mode): detects moves, renames, deletions."""
    out = {}
    for p in sorted(folder.rglob("*")):
        out[str(p.relative_to(folder))] = (
            "dir" if p.is_dir() else "file",
            None if p.is_dir() else p.read_bytes(),
            stat.S_IMODE(p.stat().st_mode),
        )
    return out


def _cli(*args, cwd=None):
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=120)


def _cli_here(capsys, *args):
    """The command run by cli.main in this process, as the CompletedProcess `_cli` gives."""
    from usdlightvol import cli

    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out, err)


# -- 1. only the bake's own outputs ------------------------------------------------------------


def test_output_onto_a_directory_is_refused_and_nothing_moves(tmp_path, monkeypatch, capsys):
    src = _src(tmp_path)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "keep.txt").write_text("mine")
    before = _tree(tmp_path)
    with pytest.raises(BakeError, match="is a folder"):
        usdlightvol.bake(str(src), output=str(tmp_path / "d"), samples=1)
    monkeypatch.chdir(tmp_path)
    r = _cli_here(capsys, "bake", "s.usda", "-o", ".")  # -o . once moved the working directory
    assert r.returncode == 1 and "is a folder" in r.stderr and "Traceback" not in r.stderr
    assert _tree(tmp_path) == before


def test_a_folder_where_a_data_file_goes_is_refused(tmp_path):
    src = _src(tmp_path)
    (tmp_path / "s.lightvolumes.exr").mkdir()  # squats the atlas's name
    (tmp_path / "s.lightvolumes.exr" / "x").write_text("x")
    before = _tree(tmp_path)
    with pytest.raises(BakeError, match="s.lightvolumes.exr: the output is a folder"):
        usdlightvol.bake(str(src), samples=1)
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("mode", [0o640, 0o660, 0o600, 0o664])
def test_in_place_bake_keeps_the_layer_mode(tmp_path, mode):
    src = _src(tmp_path)
    src.chmod(mode)
    usdlightvol.bake(str(src), samples=1)
    assert stat.S_IMODE(src.stat().st_mode) == mode
    assert Usd.Stage.Open(str(src)).GetPrimAtPath("/World/Vol").GetAttribute(schema.ATLAS_FILE).Get()


def test_rebake_keeps_data_file_modes_and_owner(tmp_path):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=1)
    vdb_file = tmp_path / "s.World_Vol.vdb"
    vdb_file.chmod(0o600)
    if os.geteuid() == 0:
        os.chown(src, 4321, 4322)
    usdlightvol.bake(str(src), samples=1, seed=3)
    assert stat.S_IMODE(vdb_file.stat().st_mode) == 0o600
    if os.geteuid() == 0:
        assert (src.stat().st_uid, src.stat().st_gid) == (4321, 4322)


def test_read_only_layer_is_refused_not_replaced(tmp_path):
    src = _src(tmp_path)
    src.chmod(0o444)
    before = _tree(tmp_path)
    with pytest.raises(BakeError, match="read-only.*not replaced"):
        usdlightvol.bake(str(src), samples=1)
    existing = tmp_path / "o.usda"
    existing.write_text("#usda 1.0\n")
    existing.chmod(0o444)
    before = _tree(tmp_path)
    with pytest.raises(BakeError, match="o.usda: the output is read-only"):
        usdlightvol.bake(str(src), output=str(existing), samples=1)
    assert _tree(tmp_path) == before


def test_interrupt_between_renames_puts_everything_back(tmp_path, monkeypatch):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=1)
    before = _tree(tmp_path)
    real = os.replace
    calls = []

    def replace(a, b, *args, **kw):
        if str(tmp_path) in str(b):  # the bake's renames, not numba's cache files
            calls.append(b)
            if len(calls) == 2:  # after the atlas, before the layer
                raise KeyboardInterrupt
        return real(a, b, *args, **kw)

    monkeypatch.setattr(usdlightvol.usd.writeback.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        usdlightvol.bake(str(src), samples=1, seed=9)
    monkeypatch.undo()
    assert _tree(tmp_path) == before


# -- 3. formats --------------------------------------------------------------------------------


def test_usdz_in_place_is_refused_before_any_work_and_bakes_with_o(tmp_path, monkeypatch):
    src = _src(tmp_path)
    usdz = tmp_path / "s.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(usdz))
    src.unlink()
    before = _tree(tmp_path)
    called = []
    monkeypatch.setattr(usdlightvol.pipeline.bake, "open_stage", lambda *a: called.append(a))
    with pytest.raises(
        BakeError,
        match=r"s.usdz: USD cannot write .usdz layers in place; bake into a new layer "
        r"with -o",
    ):
        usdlightvol.bake(str(usdz), samples=1)
    assert not called and _tree(tmp_path) == before
    monkeypatch.undo()
    out = tmp_path / "lit.usda"
    usdlightvol.bake(str(usdz), output=str(out), samples=1)
    lit = Usd.Stage.Open(str(out))
    assert lit.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath


@pytest.mark.parametrize("name", ["out.txt", "out.usdz", "out", "out.abc", "out.USDX"])
def test_output_must_name_a_usd_layer_format(tmp_path, name):
    src = _src(tmp_path)
    before = _tree(tmp_path)
    with pytest.raises(BakeError, match=r"must be a USD layer named .usda, .usdc or .usd"):
        usdlightvol.bake(str(src), output=str(tmp_path / name), samples=1)
    assert _tree(tmp_path) == before


@pytest.mark.parametrize("name", ["o.usda", "o.usdc", "o.usd", "O.USDA"])
def test_every_usd_layer_format_is_written(tmp_path, name):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), output=str(tmp_path / name), samples=1)
    assert Usd.Stage.Open(str(tmp_path / name)).GetPrimAtPath("/World/Vol").GetAttribute(schema.ATLAS_FILE).Get()


# -- 4. live stages ----------------------------------------------------------------------------


def test_in_memory_stage_bakes_into_its_edit_target_with_data_dir(tmp_path):
    stage = _scene(new_stage())
    with pytest.raises(BakeError, match="data_dir="):
        usdlightvol.bake(stage, samples=1)
    cache = tmp_path / "cache"
    cache.mkdir()
    result = usdlightvol.bake(stage, samples=8, data_dir=str(cache))
    assert result.layer == stage.GetRootLayer().identifier
    atlas = stage.GetPrimAtPath("/World/Vol").GetAttribute(schema.ATLAS_FILE).Get()
    assert Path(atlas.path).is_absolute() and Path(atlas.resolvedPath) == cache / "stage.lightvolumes.exr"
    assert sorted(p.name for p in cache.iterdir()) == ["stage.World_Vol.vdb", "stage.lightvolumes.exr"]
    lit = usdlightvol.evaluate(stage, [[0.0, 0.0, 0.0]], [0, 1, 0])
    assert lit[0, 0] > 0 and list(tmp_path.iterdir()) == [cache]


def test_in_memory_stage_with_output_writes_the_whole_stage_and_the_bake(tmp_path):
    stage = _scene(new_stage())
    out = tmp_path / "lit.usda"
    usdlightvol.bake(stage, output=str(out), samples=8)
    disk = Usd.Stage.Open(str(out))
    assert disk.GetPrimAtPath("/World/Room") and disk.GetRootLayer().subLayerPaths == []
    assert UsdGeom.GetStageMetersPerUnit(disk) == 1.0
    # the file on disk shades exactly as the same bake authored into the live stage
    live = _scene(new_stage())
    (tmp_path / "d").mkdir()
    usdlightvol.bake(live, samples=8, data_dir=str(tmp_path / "d"))
    pts = np.array([[0.3, -0.2, 0.5], [-1.0, 1.0, 0.0]])
    assert np.array_equal(usdlightvol.evaluate(disk, pts, [0, 1, 0]), usdlightvol.evaluate(live, pts, [0, 1, 0]))


def test_live_stage_with_unsaved_edits_and_output_keeps_the_edits(tmp_path):
    src = _src(tmp_path)
    before = src.read_bytes()
    stage = Usd.Stage.Open(str(src))
    UsdLux.SphereLight.Define(stage, "/World/NewLamp").CreateIntensityAttr(5.0)  # unsaved
    usdlightvol.bake(stage, output=str(tmp_path / "lit.usda"), samples=8)
    disk = Usd.Stage.Open(str(tmp_path / "lit.usda"))
    assert disk.GetPrimAtPath("/World/NewLamp") and src.read_bytes() == before


def test_saved_live_stage_with_output_sublayers_its_file(tmp_path):
    src = _src(tmp_path)
    stage = Usd.Stage.Open(str(src))
    usdlightvol.bake(stage, output=str(tmp_path / "lit.usda"), samples=1)
    assert Sdf.Layer.FindOrOpen(str(tmp_path / "lit.usda")).subLayerPaths == ["./s.usda"]


def test_live_edit_target_in_a_usdz_is_refused(tmp_path):
    src = _src(tmp_path)
    usdz = tmp_path / "s.usdz"
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(src)), str(usdz))
    stage = Usd.Stage.Open(str(usdz))
    stage.SetEditTarget(stage.GetRootLayer())
    with pytest.raises(BakeError, match="cannot be edited"):
        usdlightvol.bake(stage, samples=1)


def test_every_volume_off_without_earlier_results_says_why(tmp_path):
    st = _scene(new_stage(str(tmp_path / "s.usda")))
    st.GetPrimAtPath("/World/Vol").CreateAttribute(schema.BAKE, Sdf.ValueTypeNames.Bool).Set(False)
    st.GetRootLayer().Save()
    with pytest.raises(
        BakeError,
        match=r"nothing to bake: every volume has lightVolume:bake = false and none has "
        r"earlier results \(/World/Vol\)",
    ):
        usdlightvol.bake(str(tmp_path / "s.usda"), samples=1)


# -- 8. concurrency ------------------------------------------------------------------------------


def test_a_second_bake_of_the_same_output_stops_clearly(tmp_path, capsys):
    src = _src(tmp_path)
    with output_lock(src):
        with pytest.raises(BakeBusy, match="another bake is writing this output"):
            usdlightvol.bake(str(src), samples=1)
        r = _cli_here(capsys, "bake", src, "--samples", "1", "--json")
        assert r.returncode == 75 and "another bake is writing" in r.stderr
        other = tmp_path / "other.usda"
        usdlightvol.bake(str(src), output=str(other), samples=1)  # other outputs are not blocked
    usdlightvol.bake(str(src), samples=1)  # released


def test_two_layers_writing_one_data_folder_do_not_race(tmp_path):
    """The lock is keyed on the data files too: a bake into another layer whose atlas is the one
    being written waits for nobody and stops (issue 22, item 4)."""
    src = _src(tmp_path)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    data = tmp_path / "data"
    data.mkdir()
    with output_lock(data / "x.lightvolumes.exr"):  # a bake of a/x.usda with data_dir=data holds it
        with pytest.raises(BakeBusy, match="x.lightvolumes.exr"):
            usdlightvol.bake(str(src), output=str(tmp_path / "b" / "x.usda"), data_dir=str(data), samples=1)
    usdlightvol.bake(str(src), output=str(tmp_path / "b" / "x.usda"), data_dir=str(data), samples=1)


def _lock_holder(path: Path) -> str:
    import hashlib

    from usdlightvol.usd.writeback import lock_dir

    f = lock_dir() / f"{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:20]}.lock"
    return f.read_text() if f.exists() else ""


def _start_long_bake(src: Path) -> subprocess.Popen:
    """A CLI bake that runs for minutes; returns once it holds the output's lock and traces."""
    proc = subprocess.Popen(
        CLI + ["bake", str(src), "--samples", "65536"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.time() + 60
    while _lock_holder(src) != f"process {proc.pid}" and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    time.sleep(0.5)  # into the tracing
    assert proc.poll() is None, proc.communicate()
    return proc


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_concurrent_cli_bakes_of_one_output_second_stops_first_unharmed(tmp_path):
    src = _src(tmp_path, resolution=(8, 8, 8))
    before = _tree(tmp_path)
    first = _start_long_bake(src)
    second = _cli("bake", src, "--samples", "1")
    assert second.returncode == 75 and f"another bake is writing this output (process {first.pid})" in second.stderr
    first.terminate()
    first.communicate(timeout=60)
    assert first.returncode == 143 and _tree(tmp_path) == before


# -- 7. SIGTERM ----------------------------------------------------------------------------------


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    src = _src(tmp_path, resolution=(8, 8, 8))
    before = _tree(tmp_path)
    proc = _start_long_bake(src)
    t0 = time.time()
    proc.terminate()
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert time.time() - t0 < 5  # stops within a chunk or so
    assert _tree(tmp_path) == before


def test_a_read_only_earlier_result_is_refused_before_tracing(tmp_path, monkeypatch):
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=1)
    (tmp_path / "s.World_Vol.vdb").chmod(0o444)
    before = _tree(tmp_path)
    traced = []
    monkeypatch.setattr(usdlightvol.pipeline.tracing, "trace_volumes", lambda *a, **k: traced.append(a))
    with pytest.raises(BakeError, match=r"s.World_Vol.vdb: the output is read-only"):
        usdlightvol.bake(str(src), samples=1, force=True)  # a re-bake that replaces it
    assert not traced and _tree(tmp_path) == before


def test_a_signal_inside_a_compiled_kernel_still_exits_as_that_signal(tmp_path, monkeypatch, capsys):
    """A SIGTERM or Ctrl-C handler that raises while a numba kernel runs surfaces as a SystemError
    caused by it: the CLI still ends with the signal's exit code and message, not an internal error."""
    from usdlightvol import cli

    src = _src(tmp_path, resolution=(2, 2, 2))
    for stop, code, words in (
        (cli._Terminated(), 143, "terminated (SIGTERM)"),
        (KeyboardInterrupt(), 130, "interrupted"),
    ):

        def wrapped(*args, _stop=stop, **kwargs):
            raise SystemError("CPUDispatcher(<function k>) returned a result with an exception set") from _stop

        monkeypatch.setattr(cli, "_cmd_bake", wrapped)
        assert cli.main(["bake", str(src)]) == code
        err = capsys.readouterr().err
        assert words in err and "internal error" not in err
