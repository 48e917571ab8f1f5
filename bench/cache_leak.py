"""Light the radiance cache carries through thin walls: two sealed rooms sharing a wall, a lamp
in one only, so the dark room's exact answer is 0; the wall at many offsets against the cache's
grid.  Prints, per wall thickness and offset, the dark room's mean L0 with the cache on as a
fraction of the lit room's mean (cache off it is exactly 0), and its worst voxel.

    .venv/bin/python bench/cache_leak.py                       # 2 cm and 10 cm walls, 8 offsets
    .venv/bin/python bench/cache_leak.py --thickness 0.02 --offsets 16 --samples 64
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from pxr import UsdLux

import usdlightvol
from usdlightvol.store import vdb
from usdlightvol.usd.author import material, mesh, new_stage, place, volume

ROOM = (4.0, 2.5, 3.0)  # x, y, z extent of the two rooms together (m); the wall is at x = wall
RES = (16, 5, 6)


def box(st, path: str, lo, hi, mat, inward: bool = False) -> None:
    """An axis-aligned box from corner lo to corner hi (outward normals unless inward)."""
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    pts = [(x, y, z) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    mesh(st, path, pts, [f[::-1] for f in faces] if inward else faces, mat)


def two_rooms(folder: Path, wall: float, thickness: float, res=RES) -> Path:
    """Rooms x in [-2, wall] (lit by a sphere lamp) and [wall + thickness, 2] (dark), sealed; one
    volume over both, its voxels inside the wall marked invalid by the bake."""
    st = new_stage(str(folder / "rooms.usda"))
    grey = material(st, "/World/Grey", (0.7, 0.7, 0.7))
    hx, hy, hz = (e / 2 for e in ROOM)
    box(st, "/World/Shell", (-hx, 0.0, -hz), (hx, 2 * hy, hz), grey, inward=True)
    box(st, "/World/Wall", (wall, -0.1, -hz - 0.1), (wall + thickness, 2 * hy + 0.1, hz + 0.1), grey)
    lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
    lamp.CreateRadiusAttr(0.1)
    lamp.CreateIntensityAttr(50.0)
    place(lamp, ((wall - hx) / 2, 1.8, 0.0))
    volume(
        st, "/World/Vol", centre=(0.0, hy, 0.0), size=(ROOM[0] - 0.02, ROOM[1] - 0.02, ROOM[2] - 0.02), resolution=res
    )
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "rooms.usda"


def sides(path: Path, wall: float, thickness: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(L0 (N,), lit mask, dark mask) of the baked volume's valid voxels away from the wall."""
    data = vdb.read(str(path.with_name("rooms.World_Vol.vdb")))
    rx, ry, rz = data["resolution"]
    i = np.arange(rx * ry * rz) % rx
    x = -ROOM[0] / 2 + 0.01 + (i + 0.5) * (ROOM[0] - 0.02) / rx
    valid = data["validity"] > 0.5
    L0 = data["L0"].mean(axis=1)
    return L0, valid & (x < wall - 0.05), valid & (x > wall + thickness + 0.05)


def leak(wall: float, thickness: float, samples: int, seed: int, cache: bool = True) -> tuple[float, float]:
    """(dark mean / lit mean, worst dark voxel / lit mean) of one bake."""
    with tempfile.TemporaryDirectory() as tmp:
        src = two_rooms(Path(tmp), wall, thickness)
        usdlightvol.bake(str(src), samples=samples, seed=seed, cache=cache)
        L0, lit, dark = sides(src, wall, thickness)
    lit_mean = float(L0[lit].mean())
    return float(L0[dark].mean()) / lit_mean, float(L0[dark].max()) / lit_mean


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--thickness", type=float, nargs="+", default=[0.02, 0.1])
    ap.add_argument("--offsets", type=int, default=8, help="wall positions over 0.4 m (a few cache cells)")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print("| wall m | thickness m | dark mean / lit mean | worst dark voxel / lit mean |")
    print("|---|---|---|---|")
    worst = 0.0
    for t in args.thickness:
        for w in np.linspace(-0.3, 0.1, args.offsets):
            mean, top = leak(float(w), t, args.samples, args.seed)
            worst = max(worst, mean)
            print(f"| {w:+.3f} | {t:.3f} | {mean:.2e} | {top:.2e} |", flush=True)
    print(f"\nworst dark mean / lit mean: {worst:.2e} (exact: 0; cache off: 0)")


if __name__ == "__main__":
    main()


def case(offsets: int = 4, samples: int = 16) -> dict:
    """The row of ./dev bench's cases: the worst dark-room leak over a few 2 cm wall offsets."""
    import time

    t0 = time.process_time()
    leaks = [leak(float(w), 0.02, samples, 0)[0] for w in np.linspace(-0.3, 0.1, offsets)]
    return {
        "case": f"thin wall, dark room beside a lit one ({offsets} offsets)",
        "voxels": int(np.prod(RES)),
        "seconds": time.process_time() - t0,
        "samples": samples,
        "bias": max(leaks),
        "detail": f"worst dark mean / lit mean {max(leaks):.2e} (exact 0; bench/cache_leak.py)",
    }
