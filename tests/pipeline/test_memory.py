"""Bounded memory: a bake's peak RSS grows with the voxel count only by a few times its results.

The documented bound (README, "Bounded memory"): peak RSS <= RSS before the bake
+ FIXED_MIB + BYTES_PER_VOXEL x voxels; the integrator's whole-volume accumulators alone
(768 bytes per voxel, what the bake held before it streamed work units) would break it.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from usdlightvol.pipeline.workunits import RESULT_BYTES_PER_VOXEL

ROOT = Path(__file__).resolve().parents[2]
FIXED_MIB = 200
BYTES_PER_VOXEL = 640  # about 3 x the 208 result bytes per voxel (atlas, VDB grids, copies)


@pytest.mark.slow
def test_peak_memory_within_documented_bound():
    n = 96
    out = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "memory.py"), str(n), "--no-room", "--samples", "8"],
        capture_output=True,
        text=True,
        timeout=900,
        check=True,
    )
    m = json.loads(out.stdout.strip().splitlines()[-1])
    voxels = n**3
    assert m["voxels"] == voxels and m["rays"] > 0
    bound = m["rss_before_bake_mib"] + FIXED_MIB + BYTES_PER_VOXEL * voxels / 2**20
    assert m["peak_rss_mib"] <= bound, m
    # and well below what holding the integrator's accumulators for the whole volume costs
    assert m["peak_rss_mib"] - m["rss_before_bake_mib"] < 768 * voxels / 2**20 + RESULT_BYTES_PER_VOXEL * voxels / 2**20
