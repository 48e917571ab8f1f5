"""A short write fails the bake (issue 22, item 3): under a file-size limit with SIGXFSZ ignored,
pyopenvdb and OpenImageIO do not report truncated files; every file is read back before the
commit's renames, so the bake stops with one line and the earlier results stay whole."""

import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli

LIMIT = 60 * 1024  # bytes: the atlas (11 KB) fits, the VDB (100 KB) does not


def _limited():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


@pytest.mark.slow  # ~25 s: OpenVDB retries its refused writes for ~20 s before it gives up, silently
def test_a_bake_under_a_file_size_limit_fails_and_keeps_the_earlier_files(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(8, 8, 8))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    usdlightvol.bake(str(tmp_path / "s.usda"), samples=8)
    vdb = tmp_path / "s.World_Vol.vdb"
    assert vdb.stat().st_size > LIMIT
    before = {p.name: p.read_bytes() for p in sorted(tmp_path.iterdir()) if p.is_file()}
    proc = subprocess.run(
        [sys.executable, "-m", "usdlightvol.cli", "bake", str(tmp_path / "s.usda"), "--force", "--samples", "8", "-q"],
        capture_output=True,
        text=True,
        preexec_fn=_limited,
        timeout=120,
    )
    assert proc.returncode == cli.EXIT_ERROR, proc.stderr
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "does not read back whole" in err and "nothing was replaced" in err
    after = {p.name: p.read_bytes() for p in sorted(tmp_path.iterdir()) if p.is_file()}
    assert after == before and not [p for p in Path(tmp_path).iterdir() if ".tmp-" in p.name]
