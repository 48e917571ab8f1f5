"""The adaptive stopping rule's bias where light arrives by rare paths: a closed room lit by a lamp
and by a bright sky through a small ceiling hole hidden above a baffle (216 voxels); bakes to a
target error over many seeds against one fixed-count reference bake.

    .venv/bin/python bench/stopping_bias.py                          # targets 0.25, 0.1, 0.05
    .venv/bin/python bench/stopping_bias.py --targets 0.25 --seeds 40
    .venv/bin/python bench/stopping_bias.py --targets 0.01 --seeds 8 --resolution 3 \
        --max-samples 1048576 --reference-samples 1048576 --reference-seeds 1   # 0.01: 3^3 voxels, ~50 min

Prints per target: the volume's mean L0 over the seeds relative to the reference, with its
standard error (the seeds' spread and the reference's), the mean samples per voxel, and the
voxels' estimated error; a fixed-count bake at the same mean samples, for comparison (no
stopping: unbiased).  The reference is the mean of --reference-seeds fixed-count bakes: each
bake freezes one radiance cache's noise into all its voxels at once, so one bake's volume mean
scatters between seeds far more than its voxels' errors say when they are taken as independent
(4096 samples: 1.8% between seeds against 0.3% so estimated), and a single-bake reference
read as a stopping bias (-1.74% +- 0.39% at target 0.25 over 40 seeds against one 16384-sample
bake; -0.74% +- 0.57% against 16 seeds of 4096)."""

from __future__ import annotations

import argparse
import logging
import re
import tempfile
from pathlib import Path

import numpy as np
from pxr import UsdLux

import usdlightvol
from usdlightvol.store import vdb
from usdlightvol.usd.author import material, mesh, new_stage, place, volume

REFERENCE_SAMPLES = 16384


ROOM_POINTS = [(-2, 0, -2), (2, 0, -2), (2, 0, 2), (-2, 0, 2), (-2, 3, -2), (2, 3, -2), (2, 3, 2), (-2, 3, 2)]


def _room(folder: Path, name: str, walls: list[list[int]]):
    """The 4 x 3 x 4 m room's stage (albedo 0.6 walls `walls`, inward quads of ROOM_POINTS) and
    its grey material."""
    st = new_stage(str(folder / f"{name}.usda"))
    grey = material(st, "/World/Grey", (0.6, 0.6, 0.6))
    mesh(st, "/World/Room", ROOM_POINTS, walls, grey)
    return st, grey


def _finish(st, res: int) -> Path:
    """The room's small lamp and its res^3 volume; saves the stage and returns its path."""
    lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
    lamp.CreateRadiusAttr(0.05)
    lamp.CreateIntensityAttr(30.0)
    place(lamp, (-1.2, 2.0, -1.0))
    volume(st, "/World/Vol", centre=(0.0, 1.5, 0.0), size=(3.6, 2.6, 3.6), resolution=(res, res, res))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return Path(st.GetRootLayer().identifier)


def rare_room(folder: Path, res: int = 6) -> Path:
    """A 4 x 3 x 4 m closed room (albedo 0.6), a small lamp, and a 0.8 m hole in the ceiling with
    a bright sky above it and a 1.2 m baffle 0.2 m below it: the sky reaches most of the room
    only by bouncing off the baffle's top onto the ceiling, or straight through the narrow gap."""
    st, grey = _room(folder, "rare", [[3, 2, 1, 0], [1, 5, 4, 0], [2, 6, 5, 1], [3, 7, 6, 2], [0, 4, 7, 3]])
    h0, h1 = 0.6, 1.4  # the hole: x, z in [h0, h1]
    ceiling = []
    for x0, x1, z0, z1 in ((-2, h0, -2, 2), (h1, 2, -2, 2), (h0, h1, -2, h0), (h0, h1, h1, 2)):
        ceiling.append([(x0, 3, z0), (x1, 3, z0), (x1, 3, z1), (x0, 3, z1)])  # facing down
    cpts = [p for quad in ceiling for p in quad]
    mesh(st, "/World/Ceiling", cpts, [[4 * i, 4 * i + 1, 4 * i + 2, 4 * i + 3] for i in range(4)], grey)
    b = 0.6
    c = 1.0
    baffle = [(c - b, 2.8, c - b), (c - b, 2.8, c + b), (c + b, 2.8, c + b), (c + b, 2.8, c - b)]
    m = mesh(st, "/World/Baffle", baffle, [[0, 1, 2, 3]], grey)
    m.CreateDoubleSidedAttr(True)
    sky = UsdLux.DomeLight.Define(st, "/World/Sky")
    sky.CreateIntensityAttr(20.0)
    return _finish(st, res)


def keyhole_room(folder: Path, res: int = 6) -> Path:
    """The same 4 x 3 x 4 m closed room with its lamp, lit from outside only through a 0.3 m
    square hole in its +x wall: a sky, and a sun whose beam through the hole makes a small bright
    patch on the floor (a caustic-like source: most voxels see its light only off that patch)."""
    st, grey = _room(folder, "keyhole", [[3, 2, 1, 0], [4, 5, 6, 7], [1, 5, 4, 0], [3, 7, 6, 2], [0, 4, 7, 3]])
    y0, y1, z0, z1 = 1.5, 1.8, -0.15, 0.15  # the hole in the x = 2 wall
    ys, zs = (0.0, y0, y1, 3.0), (-2.0, z0, z1, 2.0)
    wpts = [(2.0, y, z) for y in ys for z in zs]
    faces = [[4 * a + b, 4 * a + b + 1, 4 * (a + 1) + b + 1, 4 * (a + 1) + b] for a in range(3) for b in range(3)]
    faces = [f for f, (a, b) in zip(faces, [(a, b) for a in range(3) for b in range(3)]) if (a, b) != (1, 1)]
    mesh(st, "/World/WallEast", wpts, faces, grey)  # faces -x, into the room
    sky = UsdLux.DomeLight.Define(st, "/World/Sky")
    sky.CreateIntensityAttr(5.0)
    sun = place(UsdLux.DistantLight.Define(st, "/World/Sun"), rotate=(0, 90, -40))
    sun.CreateIntensityAttr(20.0)
    sun.CreateNormalizeAttr(True)
    sun.CreateAngleAttr(0.53)
    return _finish(st, res)


SCENES = {"rare": "rare_room", "keyhole": "keyhole_room"}


def bake_mean(src: Path, **kw) -> tuple[float, float, float, float, float]:
    """(mean L0 over voxels and channels, its estimated standard error, mean samples per voxel,
    estimated relative error L0, fraction of voxels left above the target at the cap) of one
    bake of src (into its own layer)."""
    out = src.with_name("out.usda")
    result = usdlightvol.bake(str(src), output=str(out), force=True, **kw)
    data = vdb.read(str(out.with_name("out.World_Vol.vdb")))
    valid = data["validity"] > 0.5
    L0 = data["L0"][valid]
    se = np.asarray(data["stderr"])[valid]
    mean = float(L0.mean())
    se_mean = float(np.sqrt(np.sum(se**2)) / se.size)  # voxels and channels independent
    v = result.volumes[0]
    over = [re.search(r"\((\d+) of (\d+) voxels", w) for w in result.warnings]
    left = sum(int(m.group(1)) / int(m.group(2)) for m in over if m)
    return mean, se_mean, float(v.samples), float(v.error_L0), left


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--targets", type=float, nargs="+", default=[0.25, 0.1, 0.05])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--max-samples", type=int, default=16384)
    ap.add_argument("--samples", type=int, default=16, help="samples per round of the adaptive bakes")
    ap.add_argument("--resolution", type=int, default=6, help="voxels per axis (6: 216 voxels)")
    ap.add_argument("--scene", choices=list(SCENES), default="rare", help="rare: the hidden ceiling hole; keyhole")
    ap.add_argument("--reference-samples", type=int, default=4096)
    ap.add_argument("--no-cache", action="store_true", help="every bake with whole paths (no radiance cache)")
    ap.add_argument(
        "--reference-seeds",
        type=int,
        default=16,
        help="the reference as the mean of this many fixed-count bakes (each with its own radiance cache: "
        "one bake freezes one cache's noise into the reference), its error from their spread",
    )
    args = ap.parse_args()
    logging.getLogger("usdlightvol").setLevel(logging.ERROR)  # voxels over the target are counted
    with tempfile.TemporaryDirectory() as tmp:
        src = globals()[SCENES[args.scene]](Path(tmp), args.resolution)
        kw = {"cache": False} if args.no_cache else {}
        if args.reference_seeds > 1:
            refs = np.array(
                [
                    bake_mean(src, samples=args.reference_samples, seed=999 + s, **kw)[0]
                    for s in range(args.reference_seeds)
                ]
            )
            ref, ref_se = float(refs.mean()), float(refs.std(ddof=1) / np.sqrt(len(refs)))
        else:
            ref, ref_se, *_ = bake_mean(src, samples=args.reference_samples, seed=999, **kw)
        print(
            f"reference: {args.reference_samples} samples x {args.reference_seeds} seeds, "
            f"mean L0 {ref:.5f} +- {ref_se / ref:.3%}"
        )
        print(
            "| target | mean L0 / reference - 1 | samples / voxel | est. error L0 | over target | fixed count, same samples |"
        )
        print("|---|---|---|---|---|---|")
        for target in args.targets:
            rows = np.array(
                [
                    bake_mean(
                        src, samples=args.samples, seed=s, target_error=target, max_samples=args.max_samples, **kw
                    )
                    for s in range(args.seeds)
                ]
            )
            rel = rows[:, 0] / ref - 1.0
            se = np.hypot(rel.std(ddof=1) / np.sqrt(len(rel)), ref_se / ref)
            n = int(round(rows[:, 2].mean()))
            fixed = (
                np.array([bake_mean(src, samples=n, seed=100 + s, **kw)[0] for s in range(min(args.seeds, 8))]) / ref
                - 1
            )
            fse = np.hypot(fixed.std(ddof=1) / np.sqrt(len(fixed)), ref_se / ref)
            print(
                f"| {target:g} | {rel.mean():+.2%} +- {se:.2%} | {n} | {rows[:, 3].mean():.2%} | {rows[:, 4].mean():.0%} | "
                f"{fixed.mean():+.2%} +- {fse:.2%} |",
                flush=True,
            )


if __name__ == "__main__":
    main()


def case(seeds: int = 8, target: float = 0.25) -> dict:
    """The row of ./dev bench's cases: the mean over seeds of a bake to `target` on the rare-path
    room against a reference of 8 seeds of 4096 samples, with its standard error."""
    import time

    t0 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        src = rare_room(Path(tmp))
        refs = np.array([bake_mean(src, samples=4096, seed=999 + s)[0] for s in range(8)])  # 8 caches
        ref, ref_se = float(refs.mean()), float(refs.std(ddof=1) / np.sqrt(len(refs)))
        rows = np.array([bake_mean(src, samples=16, seed=s, target_error=target) for s in range(seeds)])
    rel = rows[:, 0] / ref - 1.0
    se = float(np.hypot(rel.std(ddof=1) / np.sqrt(len(rel)), ref_se / ref))
    return {
        "case": f"rare paths, bake to target {target:g} ({seeds} seeds)",
        "voxels": 216,
        "seconds": time.process_time() - t0,
        "samples": float(rows[:, 2].mean()),
        "bias": float(rel.mean()),
        "detail": f"mean L0 / reference (8 x 4096 samples) - 1: {rel.mean():+.2%} +- {se:.2%} (bench/stopping_bias.py)",
    }
