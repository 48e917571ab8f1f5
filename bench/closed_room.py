"""A closed room of albedo 0.8 lit by one ceiling RectLight: the default bake against Mitsuba 3.

    .venv/bin/python bench/closed_room.py              # bake with default settings, compare
    .venv/bin/python bench/closed_room.py --reference  # make bench/reference/closed_room_10.npz once

The room is a 4 m cube of one-sided walls facing inward (albedo 0.8: most of the light is
indirect), a 1 m x 1 m RectLight (intensity 10) 1 cm under the ceiling facing down, and a
10^3 light volume spanning 3.6 m in its middle.  The reference is bench/mitsuba_ref.py at
REF_SPP samples per voxel centre (split estimator).  Errors as in bench/run.py: RMS over valid
voxels relative to the reference's mean L0, the reference's own noise removed in quadrature.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from measure import centres, errors, mitsuba
from pxr import UsdLux

from usdlightvol.usd.author import cube, material, new_stage, place, volume

ROOT = Path(__file__).resolve().parents[1]

RES = 10
REF_SPP = 32768
REFERENCE = ROOT / "bench" / "reference" / f"closed_room_{RES}.npz"
VOLUME = "/Room/LightVolume"


def make_stage(folder: Path) -> Path:
    path = folder / "closed_room.usda"
    st = new_stage(str(path))
    cube(st, "/Room/Walls", size=4.0, inward=True, mat=material(st, "/Room/Looks/Wall", (0.8, 0.8, 0.8)))
    light = place(UsdLux.RectLight.Define(st, "/Room/Lamp"), translate=(0.0, 1.99, 0.0), rotate=(-90, 0, 0))
    light.CreateWidthAttr(1.0)
    light.CreateHeightAttr(1.0)
    light.CreateIntensityAttr(10.0)
    volume(st, VOLUME, size=(3.6, 3.6, 3.6), resolution=(RES, RES, RES))
    st.GetRootLayer().Save()
    return path


def measure(samples: int | None = None, make_reference: bool = False) -> dict:
    """Bake the room (default settings, or a fixed count) and compare with the reference."""

    import usdlightvol
    from usdlightvol.store import vdb

    with tempfile.TemporaryDirectory() as tmp:
        stage = make_stage(Path(tmp))
        points = centres(stage)
        if make_reference or not REFERENCE.exists():
            print(f"making {REFERENCE.name}: Mitsuba at {REF_SPP} spp (once)...", flush=True)
            mitsuba(stage, points, REF_SPP, 4242, REFERENCE)
        ref = dict(np.load(REFERENCE))
        if not np.allclose(ref["points"], points):
            raise SystemExit(f"{REFERENCE} was made for other points; delete it and run again")
        t0 = time.perf_counter()
        result = usdlightvol.bake(str(stage), output=str(Path(tmp) / "out.usda"), samples=samples)
        wall = time.perf_counter() - t0
        g = vdb.read(result.volumes[0].vdb_file)
        valid = g["validity"] > 0
        row = {
            "case": "closed room, albedo 0.8, one RectLight",
            "setting": "default" if samples is None else f"s{samples}",
            "voxels": int(len(points)),
            "seconds": wall,
            "samples": float(result.volumes[0].samples),
            "reference": {"spp": int(ref["spp"]), "method": str(ref["method"])},
        }
        row.update(errors(g["L0"], g["L1"], ref, valid))
        mean = float(ref["L0"][valid].mean())
        row["estimated_error_L0"] = float(np.sqrt(np.mean(g["stderr"][valid] ** 2)) / mean)
        row["estimated_error_L1"] = float(np.sqrt(np.mean(g["stderrL1"][valid] ** 2)) / mean)
        row["estimated_error"] = max(row["estimated_error_L0"], row["estimated_error_L1"])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reference", action="store_true", help="make the Mitsuba reference (once)")
    ap.add_argument("--samples", type=int, default=None, help="a fixed count instead of the default")
    args = ap.parse_args(argv)
    r = measure(args.samples, args.reference)
    print(
        f"closed room (albedo 0.8) {RES}^3, {r['setting']}: {r['seconds']:.1f} s, {r['samples']:.0f} samples/voxel; "
        f"measured L0 {100 * r['error_L0']:.2f}% L1 {100 * r['error_L1']:.2f}% (raw {100 * r['error_L0_raw']:.2f}% / "
        f"{100 * r['error_L1_raw']:.2f}%); estimated L0 {100 * r['estimated_error_L0']:.2f}% "
        f"L1 {100 * r['estimated_error_L1']:.2f}%"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
