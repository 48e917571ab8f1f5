"""Ctrl-C during the tracing of a CLI bake, sent when the bake itself reports that it is tracing
(its first progress line on stderr), not after a guessed delay."""

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests.support.scenes import cube, material, new_stage, volume

PROGRESS = re.compile(r"tracing (\S+) \((\d+) of (\d+)\):\s+(\d+)%")


def _stage(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/Vol", size=(3, 3, 3), resolution=(12, 12, 12))
    st.GetRootLayer().Save()
    return tmp_path / "s.usda"


def _read_into(stream, chunks):
    for chunk in iter(lambda: os.read(stream.fileno(), 4096), b""):
        chunks.append(chunk)


@pytest.mark.slow  # end to end (a subprocess or a cluster): CI's -m slow pass
def test_ctrl_c_while_tracing_leaves_input_untouched_and_no_files(tmp_path):
    src = _stage(tmp_path)
    before = src.read_bytes()
    names = sorted(os.listdir(tmp_path))
    proc = subprocess.Popen(
        [sys.executable, "-m", "usdlightvol.cli", "bake", str(src), "--samples", "100000", "--threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        chunks: list[bytes] = []
        reader = threading.Thread(target=_read_into, args=(proc.stderr, chunks), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60
        seen = None
        while seen is None and time.monotonic() < deadline and proc.poll() is None:
            seen = PROGRESS.search(b"".join(chunks).decode(errors="replace"))
            time.sleep(0.02)
        assert seen is not None, "the bake never reported progress: " + b"".join(chunks).decode(errors="replace")
        volume, pct = seen.group(1), int(seen.group(4))
        assert volume == "/Vol" and pct < 100  # tracing has started and is far from finished
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        reader.join(timeout=10)
        err = b"".join(chunks).decode(errors="replace")
        assert proc.returncode == 130, err
        assert "interrupted; the input is untouched" in err and "Traceback" not in err
        assert src.read_bytes() == before and sorted(os.listdir(tmp_path)) == names
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
