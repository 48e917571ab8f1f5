"""The write phase against the number of volumes: N one-voxel volumes in a closed room, baked at
8 samples; wall seconds of each phase (from the bake's progress reports) and seconds per volume.

    .venv/bin/python bench/many_volumes.py                  # 100, 1000 and 10000 volumes
    .venv/bin/python bench/many_volumes.py --counts 1000    # one count

A linear write phase keeps "writing files / volume" flat as N grows."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import usdlightvol
from usdlightvol.usd.author import cube, material, new_stage, volume


def stage_of(folder: Path, n: int) -> Path:
    st = new_stage(str(folder / "many.usda"))
    k = max(1, round(n ** (1 / 3)) + 1)
    cube(st, "/World/Room", size=2.0 * k, inward=True, mat=material(st, "/World/M", (0.5,) * 3, (1, 1, 1)))
    for i in range(n):
        centre = (i % k - k / 2, (i // k) % k - k / 2, i // (k * k) - k / 2)
        volume(st, f"/World/V{i}", centre=centre, size=(0.5, 0.5, 0.5), resolution=(1, 1, 1))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    return folder / "many.usda"


def phases(path: Path) -> dict[str, float]:
    """Seconds from the start of the bake to the first report of each phase, and the total."""
    marks: dict[str, float] = {}
    t0 = time.perf_counter()

    def progress(fraction: float, status: str) -> None:
        marks.setdefault(status.split(" (")[0].split(" /")[0], time.perf_counter() - t0)

    usdlightvol.bake(str(path), samples=8, progress=progress)
    marks["total"] = time.perf_counter() - t0
    return marks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--counts", type=int, nargs="+", default=[100, 1000, 10000])
    args = ap.parse_args()
    print("| volumes | reading + tracing s | writing files s | writing / volume ms | total s |")
    print("|---|---|---|---|---|")
    for n in args.counts:
        with tempfile.TemporaryDirectory() as tmp:
            m = phases(stage_of(Path(tmp), n))
        write = m["total"] - m.get("writing files", m["total"])
        print(
            f"| {n} | {m['total'] - write:.1f} | {write:.1f} | {1000 * write / n:.2f} | {m['total']:.1f} |", flush=True
        )


if __name__ == "__main__":
    main()
