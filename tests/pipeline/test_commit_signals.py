"""The commit's renames are all-or-nothing whatever instant a signal or an exception arrives:
a signal is held back across the renames and undoes them; an exception raised right after any
single os.replace returns is undone from the file system's state (issue 22, item 5)."""

import os
import signal
import stat
import time
from pathlib import Path

import pytest

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli


def _src(folder: Path) -> Path:
    st = new_stage(str(folder / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(2, 2, 2))
    volume(st, "/World/Vol2", size=(1, 1, 1), resolution=(2, 2, 2))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "s.usda"


def _tree(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): (p.read_bytes(), stat.S_IMODE(p.stat().st_mode))
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _renames_of_one_bake(src: Path, monkeypatch) -> int:
    """How many os.replace calls one re-bake of src makes in its folder."""
    calls = []
    real = os.replace

    def counting(a, b, *args, **kw):
        if Path(b).parent == src.parent:
            calls.append(b)
        return real(a, b, *args, **kw)

    monkeypatch.setattr(os, "replace", counting)
    usdlightvol.bake(str(src), samples=8, seed=1, force=True, threads=1)
    monkeypatch.setattr(os, "replace", real)
    return len(calls)


@pytest.fixture
def baked(tmp_path, monkeypatch):
    """A baked stage (in place, so the re-bake replaces the input layer, the atlas and two VDBs)."""
    src = _src(tmp_path)
    usdlightvol.bake(str(src), samples=8, threads=1)
    n = _renames_of_one_bake(src, monkeypatch)
    assert n == 4  # atlas, two VDBs, the layer
    return src, n


def _after_the_kth_rename(monkeypatch, folder: Path, k: int, action):
    real = os.replace
    count = [0]

    def replace(a, b, *args, **kw):
        out = real(a, b, *args, **kw)
        if Path(b).parent == folder:
            count[0] += 1
            if count[0] == k:
                action()
        return out

    monkeypatch.setattr(os, "replace", replace)


@pytest.mark.parametrize(
    "sig, code",
    [
        (signal.SIGINT, cli.EXIT_SIGINT),
        pytest.param(signal.SIGTERM, cli.EXIT_SIGTERM, marks=pytest.mark.slow),  # the same path, a second signal
    ],
)
def test_a_signal_after_any_single_rename_leaves_every_file_as_it_was(baked, monkeypatch, capsys, sig, code):
    src, n = baked
    before = _tree(src.parent)
    for k in range(1, n + 1):
        _after_the_kth_rename(monkeypatch, src.parent, k, lambda: os.kill(os.getpid(), sig))
        rc = cli.main(["bake", str(src), "--samples", "16", "--seed", "3", "--force", "--threads", "1", "-q"])
        monkeypatch.undo()
        err = capsys.readouterr().err
        assert rc == code, (k, err)
        assert "untouched" in err and "Traceback" not in err
        assert _tree(src.parent) == before, f"a signal after rename {k} of {n} changed files"


def test_an_exception_right_after_any_single_rename_is_undone(baked, monkeypatch):
    src, n = baked
    before = _tree(src.parent)

    def boom():
        raise KeyboardInterrupt

    for k in range(1, n + 1):
        _after_the_kth_rename(monkeypatch, src.parent, k, boom)
        with pytest.raises(KeyboardInterrupt):
            usdlightvol.bake(str(src), samples=16, seed=3, force=True, threads=1)
        monkeypatch.undo()
        assert _tree(src.parent) == before, f"an exception after rename {k} of {n} changed files"


def test_a_signal_whose_handler_returns_still_stops_the_commit(baked, monkeypatch):
    src, n = baked
    before = _tree(src.parent)
    seen = []
    previous = signal.signal(signal.SIGHUP, lambda *a: seen.append(a[0]))
    try:
        _after_the_kth_rename(monkeypatch, src.parent, 2, lambda: os.kill(os.getpid(), signal.SIGHUP))
        with pytest.raises(usdlightvol.BakeCancelled, match="every file is as it was"):
            usdlightvol.bake(str(src), samples=16, seed=3, force=True, threads=1)
    finally:
        signal.signal(signal.SIGHUP, previous)
    assert seen == [signal.SIGHUP] and _tree(src.parent) == before


def test_without_a_signal_the_rebake_commits(baked):
    src, _ = baked
    before = _tree(src.parent)
    usdlightvol.bake(str(src), samples=16, seed=3, force=True, threads=1)
    after = _tree(src.parent)
    assert after.keys() == before.keys() and after != before  # same files, new values, no leftovers


@pytest.mark.parametrize("stop", [KeyboardInterrupt, OSError])
def test_a_stop_while_the_vdbs_are_written_leaves_every_file_as_it_was(baked, monkeypatch, stop):
    """The VDB files are written on two threads after the layer is authored: a Ctrl-C or an
    error in one of them stops the bake with nothing replaced and no temporary file left, and
    no VDB is written after the bake has returned."""
    from usdlightvol.store import vdb

    src, _ = baked
    before = _tree(src.parent)
    real, calls = vdb.write, []

    def failing(path, *args, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise stop("stopped while writing")
        return real(path, *args, **kw)

    monkeypatch.setattr(vdb, "write", failing)
    with pytest.raises(stop):
        usdlightvol.bake(str(src), samples=8, seed=1, force=True, threads=2)
    written = len(calls)
    time.sleep(0.3)
    assert len(calls) == written  # no writer thread still running
    assert _tree(src.parent) == before and not [p for p in src.parent.iterdir() if ".tmp-" in p.name]
