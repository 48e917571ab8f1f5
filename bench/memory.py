"""Peak RSS and wall time of one bake of an N^3 volume (room of 12 triangles, one sphere light).

    python bench/memory.py N [--samples S] [--scheduler local:2] [--threads T] [--no-room]

Prints one JSON line: resolution, voxels, seconds, peak RSS of this process (ru_maxrss) in MiB,
and the result bytes the bake must hold (workunits.RESULT_BYTES_PER_VOXEL per voxel).
"""

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from pxr import UsdGeom, UsdLux

import usdlightvol
from usdlightvol.pipeline.workunits import RESULT_BYTES_PER_VOXEL
from usdlightvol.usd.author import cube, material, new_stage, volume


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("n", type=int)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--scheduler", default=None)
    ap.add_argument("--no-room", action="store_true", help="only the light (no geometry: no validity pre-pass)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "room.usda"
        st = new_stage(str(path))
        if not a.no_room:
            cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
        lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
        UsdGeom.XformCommonAPI(lamp).SetTranslate((0, 1.5, 0))
        lamp.CreateRadiusAttr(0.2)
        lamp.CreateIntensityAttr(20.0)
        volume(st, "/World/Vol", size=(3.8, 3.8, 3.8), resolution=(a.n, a.n, a.n))
        st.GetRootLayer().Save()
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t = time.perf_counter()
        r = usdlightvol.bake(str(path), samples=a.samples, probes=False, threads=a.threads, scheduler=a.scheduler)
        dt = time.perf_counter() - t
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "resolution": a.n,
                "room": not a.no_room,
                "voxels": a.n**3,
                "samples": a.samples,
                "seconds": round(dt, 1),
                "rays": r.rays,
                "peak_rss_mib": round(peak),
                "rss_before_bake_mib": round(before),
                "result_mib": round(a.n**3 * RESULT_BYTES_PER_VOXEL / 2**20),
            }
        )
    )


if __name__ == "__main__":
    main()
