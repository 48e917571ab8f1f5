"""The Blender add-on inside Blender (the `bpy` module, 5.0.1): installed as an extension, it
bakes a scene built with bpy and brings the volumes back; run by `./dev test -m dcc`, which
makes .venv-blender (bpy needs numpy >= 1.26, Debian 12's OpenVDB the system's 1.24)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from usdlightvol.store import vdb

ROOT = Path(__file__).resolve().parents[2]
ADDON = ROOT / "usdlightvol" / "dcc" / "blender"
pytestmark = pytest.mark.dcc


def _blender_python() -> str:
    python = os.environ.get("USDLIGHTVOL_BLENDER_PYTHON") or str(ROOT / ".venv-blender" / "bin" / "python")
    if not Path(python).exists():
        pytest.skip(f"no Python with bpy at {python}: `./dev test -m dcc` makes .venv-blender (Python 3.11 only)")
    return python


def _addon_zip(folder: Path) -> Path:
    """The add-on packed as Blender's extension installer takes it (manifest at the top)."""
    out = folder / "usdlightvol-blender.zip"
    with zipfile.ZipFile(out, "w") as z:
        for name in ("blender_manifest.toml", "__init__.py"):
            z.write(ADDON / name, name)
    return out


def test_the_addon_bakes_a_bpy_scene_and_imports_the_volumes(tmp_path):
    python = _blender_python()
    # the baker's Python for the add-on, and Blender's user folders (where it installs
    # extensions) in the test's folder, not the user's
    env = dict(os.environ, USDLIGHTVOL_PYTHON=sys.executable, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"))
    run = subprocess.run(
        [python, str(ROOT / "tests" / "dcc" / "blender_scene.py"), str(_addon_zip(tmp_path)), str(tmp_path / "bake")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    lines = [l for l in run.stdout.splitlines() if l.startswith("REPORT ")]
    assert run.returncode == 0 and lines, run.stdout[-2000:] + run.stderr[-2000:]
    report = json.loads(lines[-1][len("REPORT ") :])
    assert report["module"] == "bl_ext.user_default.usdlightvol"  # installed as an extension
    assert report["operator"] == ["FINISHED"]
    (vol,) = report["volumes"]
    assert vol["prim"] == "/root/LightVolume"
    assert {"L0", "L1r", "L1g", "L1b", "validity"} <= set(vol["grids"])  # Blender read the grids
    got = vdb.read(vol["filepath"])
    assert tuple(got["resolution"]) == (6, 6, 4)
    assert report["probes"] == [int((got["validity"] > 0.5).sum())]
    # the same exported stage baked by the CLI, the same options: the grids agree
    # within the estimated error (the same seed: bit for bit)
    marked = Path(report["layer"]).with_name("marked.usda")
    from pxr import Usd, UsdGeom

    st = Usd.Stage.Open(str(marked))  # Blender's units and axis, not the fallbacks of a new layer
    assert UsdGeom.GetStageMetersPerUnit(st) == 1.0 and UsdGeom.GetStageUpAxis(st) == "Z"
    cli = subprocess.run(
        [sys.executable, "-m", "usdlightvol.cli", "bake", str(marked), "-o", str(tmp_path / "cli.usda")]
        + ["--samples", "64", "--seed", "3", "--json", "-q"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert cli.returncode == 0, cli.stdout + cli.stderr
    want = vdb.read(json.loads(cli.stdout)["volumes"][0]["vdb_file"])
    se = np.maximum(got["stderr"], 1e-9)
    assert np.all(np.abs(got["L0"] - want["L0"]) <= 3 * se)
    assert np.array_equal(got["L0"], want["L0"])
    assert 0 < vol["error_L0"] < 0.2
    # Cancel (Esc in the UI) stops the baker once tracing: nothing written
    assert report["cancel"]["code"] == 130 and "cancel" in report["cancel"]["error"]
    assert report["cancel"]["wrote"] is False and report["cancel"]["seconds"] < 30
    assert report["flood"] is True  # 1 MB of baker log lines: the result still arrives
