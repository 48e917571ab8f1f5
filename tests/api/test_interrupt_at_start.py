"""Ctrl-C at any moment of the command, its first second of imports too, exits 130 with one line
(issue 22, item 11: a raw KeyboardInterrupt traceback, or "ImportError: numpy._core.multiarray
failed to import", exit 1)."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.scenes import cube, material, new_stage, volume

SCRIPT = Path(sys.executable).parent / "usdlightvol"  # the console script, as a user types it


@pytest.mark.slow  # seven command starts
@pytest.mark.skipif(not SCRIPT.exists(), reason="the console script is not installed beside this Python")
def test_ctrl_c_at_any_instant_of_the_start_is_one_line_and_130(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(16, 16, 16))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    before = (tmp_path / "s.usda").read_bytes()
    # from 150 ms: before that Python itself may still be starting (its site module, ~30 ms idle,
    # longer on a busy machine), which no program can catch; the package's imports take ~1.3 s
    for delay in (0.15, 0.25, 0.4, 0.6, 0.8, 1.1, 1.5):
        proc = subprocess.Popen(
            [str(SCRIPT), "bake", str(tmp_path / "s.usda"), "--samples", "65536", "-q"],
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, (delay, err)
        assert len(err.strip().splitlines()) == 1 and "interrupted" in err and "Traceback" not in err, (delay, err)
        assert (tmp_path / "s.usda").read_bytes() == before
        assert sorted(p.name for p in tmp_path.iterdir()) == ["s.usda"]
