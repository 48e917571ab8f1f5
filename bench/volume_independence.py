"""How much one volume's values change when another volume is added to the stage: the two
sealed rooms of bench/cache_leak.py (a 2 cm wall, a lamp in one room), volume A over both rooms,
and a second volume B of 6 x 6 x 6 voxels in the lit room's far corner; A baked with and without
B at the same seeds.  Prints the mean change of A's lit side (relative to its mean) and dark
side (relative to the lit mean), with standard errors over the seeds.

    .venv/bin/python bench/volume_independence.py --seeds 8
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import cache_leak
import numpy as np

import usdlightvol
from usdlightvol.usd.author import volume
from usdlightvol.usd.stage import open_stage

WALL, THICKNESS = 0.043, 0.02


def a_sides(with_b: bool, seed: int, samples: int) -> tuple[float, float]:
    """(A's lit mean, A's dark mean) of one bake."""
    with tempfile.TemporaryDirectory() as tmp:
        src = cache_leak.two_rooms(Path(tmp), WALL, THICKNESS)
        if with_b:
            st = open_stage(str(src))
            volume(st, "/World/B", centre=(-1.5, 0.5, 1.0), size=(0.8, 0.8, 0.8), resolution=(6, 6, 6))
            st.GetRootLayer().Save()
        usdlightvol.bake(str(src), samples=samples, seed=seed)
        L0, lit, dark = cache_leak.sides(src, WALL, THICKNESS)
    return float(L0[lit].mean()), float(L0[dark].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--samples", type=int, default=64)
    args = ap.parse_args()
    alone = np.array([a_sides(False, s, args.samples) for s in range(args.seeds)])
    both = np.array([a_sides(True, s, args.samples) for s in range(args.seeds)])
    lit = both[:, 0] / alone[:, 0] - 1.0
    dark = (both[:, 1] - alone[:, 1]) / alone[:, 0]
    se = lambda x: x.std(ddof=1) / np.sqrt(len(x))  # noqa: E731
    print("| A's side | change when B is added | same-seed bit-identical |")
    print("|---|---|---|")
    print(f"| lit (relative to its mean) | {lit.mean():+.3%} +- {se(lit):.3%} | {np.mean(lit == 0):.0%} of seeds |")
    print(
        f"| dark (relative to the lit mean) | {dark.mean():+.2e} +- {se(dark):.1e} | {np.mean(dark == 0):.0%} of seeds |"
    )


if __name__ == "__main__":
    main()
