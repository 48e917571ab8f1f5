"""What the benches measure with: voxel centres, Mitsuba 3 references from given points, the
measured errors against a reference, and CPU seconds.  Errors are relative to the reference's
mean L0 over valid voxels; the reference's own noise (its standard errors) is removed in
quadrature (`error_*`), the raw figure is kept (`error_*_raw`)."""

from __future__ import annotations

import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from usdlightvol.scene.scene import read_scene
from usdlightvol.usd.stage import open_stage

BENCH = Path(__file__).resolve().parent
MITSUBA_PY = BENCH / ".venv-mitsuba" / "bin" / "python"


def cpu_now() -> float:
    """CPU seconds of this process and its reaped children (worker processes, Mitsuba) so far:
    on a shared machine the work a row took, where wall seconds also count other jobs."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def centres(stage_path: Path) -> np.ndarray:
    scene = read_scene(open_stage(str(stage_path)))
    return scene.volumes[0].centres_world()


def run_mitsuba(script: str, stage_path: Path, points: np.ndarray, spp: int, seed: int, out: Path, *extra: str) -> dict:
    """bench/<script> under Mitsuba's own venv from the given points; its npz results and the
    CPU seconds it took."""
    if not MITSUBA_PY.exists():
        subprocess.run(["bash", str(BENCH / "setup_mitsuba.sh")], check=True)
    pts = Path(tempfile.mkdtemp()) / "points.npy"
    np.save(pts, points)
    c0 = cpu_now()
    args = [str(stage_path), "--points", str(pts), "--spp", str(spp), "--seed", str(seed), "--out", str(out)]
    subprocess.run(
        [str(MITSUBA_PY), str(BENCH / script), *args, *extra],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return dict(np.load(out), cpu_seconds=cpu_now() - c0)


def mitsuba(stage_path: Path, points: np.ndarray, spp: int, seed: int, out: Path, light_spp: int | None = None) -> dict:
    """Mitsuba 3 (split estimator: path-traced indirect + light-sampled direct, see
    mitsuba_ref.py) from the given points; light_spp defaults to spp / 4."""
    extra = ("--light-spp", str(light_spp)) if light_spp else ()
    return run_mitsuba("mitsuba_ref.py", stage_path, points, spp, seed, out, *extra)


def errors(L0, L1, ref, valid) -> dict:
    """Measured relative RMS errors (raw, and with the reference's own noise removed)."""
    mean = float(ref["L0"][valid].mean())
    out = {}
    for key, est, refv, se in (("L0", L0, ref["L0"], ref["L0_stderr"]), ("L1", L1, ref["L1"], ref.get("L1_stderr"))):
        raw2 = float(np.mean((est[valid] - refv[valid]) ** 2))
        noise2 = float(np.mean(se[valid] ** 2)) if se is not None else 0.0
        out[f"error_{key}_raw"] = np.sqrt(raw2) / mean
        out[f"error_{key}"] = np.sqrt(max(raw2 - noise2, 0.0)) / mean
    out["error"] = max(out["error_L0"], out["error_L1"])
    out["error_raw"] = max(out["error_L0_raw"], out["error_L1_raw"])
    return out
