"""A room lit mostly indirectly: sky and sun through one window (bench/cache_bias.py's third scene).

    .venv/bin/python bench/window_room.py --reference   # make bench/reference/window_room_12x9x12.npz once

The room is 4 m x 3 m x 4 m (x, y, z; y up, metres) of one-sided walls facing inward with a
1.6 m x 1.2 m window in the +x wall; outside, a ground plane of albedo 0.3.  A constant sky
(DomeLight, colour (0.55, 0.7, 1)) and a sun (DistantLight, 0.53 degrees, normalised intensity 3)
shine in: the sun lands as a patch on the floor, so the voxels see it only after a bounce.  The
volume spans 3.6 m x 2.6 m x 3.6 m at 12 x 9 x 12 voxels.  The reference is bench/mitsuba_ref.py
(split estimator) at REF_SPP samples per voxel centre.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from measure import centres, mitsuba
from pxr import UsdLux

from usdlightvol.usd.author import material, mesh, new_stage, place, quad, volume

ROOT = Path(__file__).resolve().parents[1]

RES = (12, 9, 12)
REF_SPP = 65536
REFERENCE = ROOT / "bench" / "reference" / "window_room_12x9x12.npz"
VOLUME = "/Room/LightVolume"
WINDOW = ((1.0, 2.2), (-0.8, 0.8))  # the window's y and z ranges in the x = 2 wall


def make_stage(folder: Path) -> Path:
    """Write the stage into folder; returns its path."""
    path = Path(folder) / "window_room.usda"
    st = new_stage(str(path))
    wall = material(st, "/Room/Looks/Wall", (0.75, 0.75, 0.72))
    floor = material(st, "/Room/Looks/Floor", (0.55, 0.45, 0.35))
    ground = material(st, "/Room/Looks/Ground", (0.3, 0.3, 0.3))
    # inward-facing walls: floor (y = 0), ceiling (y = 3), x = -2, z = -2, z = 2, and x = 2 with the window
    quad(st, "/Room/Floor", (0, 0, 0), 2.0, 1, True, floor)
    mesh(st, "/Room/Ceiling", [(-2, 3, -2), (2, 3, -2), (2, 3, 2), (-2, 3, 2)], [[0, 1, 2, 3]], wall)
    mesh(st, "/Room/WallWest", [(-2, 0, -2), (-2, 3, -2), (-2, 3, 2), (-2, 0, 2)], [[0, 1, 2, 3]], wall)
    mesh(st, "/Room/WallNorth", [(-2, 0, -2), (2, 0, -2), (2, 3, -2), (-2, 3, -2)], [[0, 1, 2, 3]], wall)
    mesh(st, "/Room/WallSouth", [(-2, 0, 2), (-2, 3, 2), (2, 3, 2), (2, 0, 2)], [[0, 1, 2, 3]], wall)
    (y0, y1), (z0, z1) = WINDOW
    ys, zs = (0.0, y0, y1, 3.0), (-2.0, z0, z1, 2.0)
    pts = [(2.0, y, z) for y in ys for z in zs]  # 4 x 4 grid; index 4 * iy + iz
    faces = [
        [4 * a + b, 4 * a + b + 1, 4 * (a + 1) + b + 1, 4 * (a + 1) + b]
        for a in range(3)
        for b in range(3)
        if (a, b) != (1, 1)
    ]
    mesh(st, "/Room/WallEast", pts, faces, wall)  # faces -x (into the room)
    mesh(st, "/Room/Ground", [(2, 0, -12), (2, 0, 12), (26, 0, 12), (26, 0, -12)], [[0, 1, 2, 3]], ground)
    sky = UsdLux.DomeLight.Define(st, "/Room/Sky")
    sky.CreateColorAttr((0.55, 0.7, 1.0))
    sky.CreateIntensityAttr(1.0)
    sun = place(UsdLux.DistantLight.Define(st, "/Room/Sun"), rotate=(-35, 70, 0))
    sun.CreateAngleAttr(0.53)
    sun.CreateColorAttr((1.0, 0.92, 0.8))
    sun.CreateIntensityAttr(3.0)
    sun.CreateNormalizeAttr(True)
    volume(st, VOLUME, centre=(0, 1.5, 0), size=(3.6, 2.6, 3.6), resolution=RES)
    st.GetRootLayer().Save()
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reference", action="store_true", help="make the Mitsuba reference (once)")
    ap.add_argument("--out", default=None, help="write the stage here instead of a temporary folder")
    args = ap.parse_args(argv)
    import tempfile

    folder = Path(args.out) if args.out else Path(tempfile.mkdtemp())
    stage = make_stage(folder)
    if args.reference:
        points = centres(stage)
        print(f"making {REFERENCE.name}: Mitsuba at {REF_SPP} spp, {len(points)} points...", flush=True)
        ref = mitsuba(stage, points, REF_SPP, 2468, REFERENCE)
        rel = np.sqrt(np.mean(ref["L0_stderr"] ** 2, axis=0)) / ref["L0"].mean(axis=0)
        print(f"wrote {REFERENCE}: {float(ref['seconds']):.0f} s; RMS stderr / mean L0 {np.round(rel, 5)}")
    else:
        print(stage)
    return 0


if __name__ == "__main__":
    sys.exit(main())
