"""Slow accuracy tests against an independent, converged reference (Mitsuba 3).

The reference bench/reference/cornell_17.npz was made once by bench/mitsuba_ref.py: Mitsuba 3
(llvm_ad_rgb, path integrator, unbounded depth) path tracing the Cornell sample from our voxel
centres, projected to the same SH (see bench/mitsuba_ref.py).  Errors are RMS over the voxels
outside geometry (validity 1), relative to the reference's mean L0.

    ./dev test -m slow
"""

from pathlib import Path

import numpy as np
import pytest

import usdlightvol
from usdlightvol.store import vdb

ROOT = Path(__file__).resolve().parents[2]
REF = ROOT / "bench" / "reference" / "cornell_17.npz"


def _less_reference_noise(est, ref, ref_stderr) -> float:
    """RMS of est - ref with the reference's own noise (its standard errors) removed in quadrature."""
    return float(np.sqrt(max(np.mean((est - ref) ** 2) - np.mean(ref_stderr**2), 0.0)))


@pytest.mark.slow
def test_cornell_default_bake_matches_mitsuba(tmp_path):
    ref = np.load(REF)
    result = usdlightvol.bake(str(ROOT / "samples" / "cornell" / "cornell.usda"), output=str(tmp_path / "c.usda"))
    grids = vdb.read(result.volumes[0].vdb_file)
    assert np.allclose(grids["grids"]["L0"].transform.indexToWorld((0, 0, 0)), ref["points"][0])
    valid = grids["validity"] > 0
    mean = ref["L0"][valid].mean()
    err0, err1 = (
        _less_reference_noise(grids[k][valid], ref[k][valid], ref[f"{k}_stderr"][valid]) / mean for k in ("L0", "L1")
    )
    est0 = np.sqrt(np.mean(grids["stderr"][valid] ** 2)) / mean
    print(
        f"Cornell 17^3: measured L0 {err0:.4f} L1 {err1:.4f} (reference noise removed), estimated L0 {est0:.4f}, "
        f"{result.seconds:.1f} s, {result.rays_per_second / 1e6:.2f} Mrays/s"
    )
    assert err0 <= 0.01 and err1 <= 0.01  # the default bake reaches 1%
    assert abs(grids["L0"][valid].mean() - mean) < 0.005 * mean  # no bias
    assert 1 / 1.5 < est0 / err0 < 1.5  # honest error estimate


@pytest.mark.slow
def test_courtyard_sky_and_sun_match_mitsuba(tmp_path):
    """Sky dome plus a 0.53 degree sun over a courtyard (Mitsuba treats the sun as a delta light,
    so shadow edges differ slightly)."""
    ref = np.load(ROOT / "bench" / "reference" / "courtyard_30x12x30.npz")
    result = usdlightvol.bake(
        str(ROOT / "samples" / "courtyard" / "courtyard.usda"), output=str(tmp_path / "y.usda"), samples=1024
    )
    grids = vdb.read(result.volumes[0].vdb_file)
    valid = grids["validity"] > 0
    mean = ref["L0"][valid].mean()
    err0 = np.sqrt(np.mean((grids["L0"][valid] - ref["L0"][valid]) ** 2)) / mean
    err1 = np.sqrt(np.mean((grids["L1"][valid] - ref["L1"][valid]) ** 2)) / mean
    print(f"courtyard: measured L0 {err0:.4f} L1 {err1:.4f}")
    assert err0 < 0.02 and err1 < 0.02
    assert abs(grids["L0"][valid].mean() - mean) < 0.005 * mean


@pytest.mark.slow
def test_closed_room_default_bake_matches_mitsuba():
    """A closed room of albedo 0.8 (mostly indirect light) at default settings lands at 1%
    (bench/closed_room.py; reference bench/reference/closed_room_10.npz, its noise removed)."""
    import sys

    sys.path.insert(0, str(ROOT / "bench"))
    import closed_room

    row = closed_room.measure()
    print(
        f"closed room: measured L0 {row['error_L0']:.4f} L1 {row['error_L1']:.4f}, estimated "
        f"{row['estimated_error_L0']:.4f} / {row['estimated_error_L1']:.4f}, {row['samples']:.0f} samples, "
        f"{row['seconds']:.1f} s"
    )
    assert row["error_L0"] <= 0.01 and row["error_L1"] <= 0.01
    assert 0.8 <= row["estimated_error_L0"] / row["error_L0"] <= 1.25
