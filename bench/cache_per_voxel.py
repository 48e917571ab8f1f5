"""The radiance cache's bias per voxel, relative to each voxel's own value: the Cornell sample
baked with the cache on and off at the same sample count; per voxel, the difference over the
two bakes' combined standard error (its RMS is 1 where the difference is noise alone).

    .venv/bin/python bench/cache_per_voxel.py                  # 4096 samples (about 1 minute)
    .venv/bin/python bench/cache_per_voxel.py --samples 1024
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import numpy as np

import usdlightvol
from usdlightvol.store import vdb

ROOT = Path(__file__).resolve().parents[1]


def bake(folder: Path, cache: bool, seed: int, samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L0 (N,), standard error (N,), valid (N,)) over rgb, of one bake of the Cornell sample."""
    out = folder / f"cache{int(cache)}.usda"
    usdlightvol.bake(str(folder / "cornell" / "cornell.usda"), samples=samples, seed=seed, cache=cache, output=str(out))
    d = vdb.read(str(out.with_name(f"cache{int(cache)}.Cornell_LightVolume.vdb")))
    return d["L0"].mean(axis=1), d["stderr"].mean(axis=1), d["validity"] > 0.5


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=4096)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        shutil.copytree(ROOT / "samples" / "cornell", folder / "cornell")
        on, se_on, valid = bake(folder, True, 1, args.samples)
        off, se_off, _ = bake(folder, False, 2, args.samples)
    m = valid & (off > 0)
    noise = np.hypot(se_on, se_off)[m]
    diff = (on - off)[m]
    z = diff / noise
    print("| voxels | RMS z | mean (on - off) / off | worst abs z | 95th pct of the noise / value |")
    print("|---|---|---|---|---|")
    print(
        f"| {m.sum()} | {np.sqrt(np.mean(z**2)):.2f} | {np.mean(diff / off[m]):+.3%} | {np.abs(z).max():.1f} | "
        f"{np.percentile(1.96 * noise / off[m], 95):.1%} |"
    )


if __name__ == "__main__":
    main()
