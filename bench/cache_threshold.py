"""When a volume pays for its own radiance cache (pipeline/caches.py, MIN_CACHED_VOXELS): a cube
volume of n^3 voxels in the middle of the Cornell sample, baked at the default 1% target with the
cache on and off, side by side in one run.  Prints wall seconds (the cache's build included),
rays, and the voxels left above the target, per size.

    .venv/bin/python bench/cache_threshold.py                 # n = 1, 2, 3, 4, 5, 6, 8
    .venv/bin/python bench/cache_threshold.py --sizes 3 5 --repeats 3
"""

from __future__ import annotations

import argparse
import logging
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

import usdlightvol
from usdlightvol.pipeline import caches
from usdlightvol.usd.author import volume
from usdlightvol.usd.stage import open_stage

SAMPLE = Path(__file__).resolve().parents[1] / "samples" / "cornell" / "cornell.usda"


def bake(n: int, cache: bool, seed: int) -> tuple[float, int, int, float]:
    """(wall seconds, rays in all, voxels over the target, estimated error) of one default bake of
    an n^3 volume."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "cornell.usda"
        shutil.copy(SAMPLE, src)
        st = open_stage(str(src))
        st.RemovePrim("/Cornell/LightVolume")
        volume(st, "/Cornell/V", centre=(277.5, 277.5, 277.5), size=(150.0, 150.0, 150.0), resolution=(n, n, n))
        st.GetRootLayer().Save()
        t0 = time.perf_counter()
        r = usdlightvol.bake(str(src), cache=cache, seed=seed)
        seconds = time.perf_counter() - t0
        rays = r.rays + (r.cache.rays if r.cache is not None else 0)
        over = [re.search(r"\((\d+) of \d+ voxels", w) for w in r.warnings]
        return seconds, rays, sum(int(m.group(1)) for m in over if m), r.volumes[0].error_L0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 2, 3, 4, 5, 6, 8])
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    caches.MIN_CACHED_VOXELS = 1  # every volume may have a cache: the comparison decides the rule
    bake(2, True, 0)  # compile the kernels before timing
    logging.getLogger("usdlightvol").setLevel(logging.ERROR)  # the over-target warnings are counted
    print(
        "| voxels | seconds, cache | seconds, paths | paths / cache | rays, cache | rays, paths | over target | error |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        on = np.array([bake(n, True, s) for s in range(args.repeats)], float)
        off = np.array([bake(n, False, s) for s in range(args.repeats)], float)
        a, b = on.mean(axis=0), off.mean(axis=0)
        print(
            f"| {n**3} | {a[0]:.2f} | {b[0]:.2f} | {b[0] / a[0]:.2f} | {a[1]:.3g} | {b[1]:.3g} | "
            f"{a[2]:.1f} / {b[2]:.1f} | {a[3]:.2%} / {b[3]:.2%} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
