"""The radiance cache's bias and speed against converged Mitsuba 3 references, cache on and off.

    .venv/bin/python bench/cache_bias.py                 # all three scenes (about 10 min on 2 cores)
    .venv/bin/python bench/cache_bias.py --scenes cornell --samples 512 --high 4096

Scenes: the Cornell sample (bench/reference/cornell_17.npz), the courtyard (sky and sun,
bench/reference/courtyard_30x12x30.npz), a room lit through a window (bench/window_room.py,
bench/reference/window_room_12x9x12.npz) and, with `--scenes "cornell 32"`, the Cornell sample
at 32^3 (bench/reference/cornell_32.npz: voxels finer than the cache's cells).  Per scene, in one run: a bake at --samples with the
cache off and on, and one at --high with the cache on.  Columns:

- cpu s: CPU seconds of the bake call, its worker processes included (the machine is shared, so CPU time, not wall);
- error: RMS over valid voxels of ours - Mitsuba, relative to the reference's mean L0, the
  reference's own noise removed in quadrature (as bench/run.py), L0 and L1;
- estimated: the bake's own estimate (RMS of its standard errors / mean L0); est/meas its ratio;
- bias: from the --high bake, sqrt(max(error^2 - estimated^2, 0)) (what the bake's noise does not
  explain: the cache's bias plus any difference of the two renderers' models, which the cache-off
  rows show as their own excess), and the signed mean bias (mean L0 over voxels vs the reference).

The speed gain at equal error is (cpu x error^2) cache off / cache on, from the --samples rows
(measured error, and the estimated one).  Writes bench/cache_bias.json.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import usdlightvol
from usdlightvol.store import vdb

ROOT = Path(__file__).resolve().parents[1]

REF = ROOT / "bench" / "reference"
OUT = ROOT / "bench" / "cache_bias.json"


def scenes(folder: Path) -> dict[str, tuple[Path, Path]]:
    import run
    import window_room

    return {
        "cornell": (ROOT / "samples" / "cornell" / "cornell.usda", REF / "cornell_17.npz"),
        "courtyard": (ROOT / "samples" / "courtyard" / "courtyard.usda", REF / "courtyard_30x12x30.npz"),
        "window room": (window_room.make_stage(folder), window_room.REFERENCE),
        # the sample at 32^3 (bench/run.py's stage): voxels half the cache's cell edge
        "cornell 32": (run.stage_at(32, folder), REF / "cornell_32.npz"),
    }


def _cpu() -> float:
    """CPU seconds of this process and its reaped children (the bake's forked workers)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def bake_row(stage: Path, ref: dict, samples: int, cache: bool, folder: Path) -> dict:
    """One bake at a fixed sample count, compared with the reference."""
    c0, t0 = _cpu(), time.perf_counter()
    out = folder / f"{stage.stem}_{samples}_{int(cache)}.usda"
    r = usdlightvol.bake(str(stage), output=str(out), samples=samples, cache=cache, probes=False, force=True)
    cpu, wall = _cpu() - c0, time.perf_counter() - t0
    g = vdb.read(r.volumes[0].vdb_file)
    if not np.allclose(g["grids"]["L0"].transform.indexToWorld((0, 0, 0)), ref["points"][0]):
        raise SystemExit(f"{stage}: the reference was made for other voxel centres")
    valid = g["validity"] > 0
    mean = float(ref["L0"][valid].mean())
    row = {"cache": cache, "samples": samples, "cpu": cpu, "wall": wall}
    for key, est_key in (("L0", "stderr"), ("L1", "stderrL1")):
        raw2 = float(np.mean((g[key][valid] - ref[key][valid]) ** 2))
        noise2 = float(np.mean(ref[f"{key}_stderr"][valid] ** 2))
        row[f"error_{key}"] = float(np.sqrt(max(raw2 - noise2, 0.0)) / mean)
        row[f"estimated_{key}"] = float(np.sqrt(np.mean(g[est_key][valid] ** 2)) / mean)
        row[f"excess_{key}"] = float(np.sqrt(max(row[f"error_{key}"] ** 2 - row[f"estimated_{key}"] ** 2, 0.0)))
    row["mean_bias"] = float(g["L0"][valid].mean() / mean - 1.0)
    row["reference_noise"] = float(np.sqrt(np.mean(ref["L0_stderr"][valid] ** 2)) / mean)
    if r.cache is not None:
        s = r.cache
        row["cache_stats"] = {
            "cells": s.cells,
            "gather_rays": s.gather_rays,
            "landing_rays": s.landing_rays,
            "cpu_seconds": s.cpu_seconds,
            "found": s.lookups[0],
            "missed": s.lookups[1],
            "unresolved": s.unresolved,
            "generations": s.generations,
        }
    return row


def on_vs_off(folder: Path, stage: Path, samples: int) -> dict:
    """RMS of (cache on - cache off) at `samples`, both bakes' noise removed in quadrature,
    relative to the cache-off mean L0: the cache's bias against whole paths (L0, L1), the raw RMS, the
    bakes' combined noise, an upper bound of the bias (two standard deviations of the noise
    subtraction, voxels taken as independent), and the signed difference of the means."""
    on, off = (_grids(folder, stage, samples, c) for c in (1, 0))
    valid = (on["validity"] > 0) & (off["validity"] > 0)
    mean = float(off["L0"][valid].mean())
    out = {}
    nvox = int(valid.sum())
    for key, se in (("L0", "stderr"), ("L1", "stderrL1")):
        d2 = float(np.mean((on[key][valid] - off[key][valid]) ** 2))
        n2 = float(np.mean(on[se][valid] ** 2 + off[se][valid] ** 2))
        out[f"vs_off_{key}"] = float(np.sqrt(max(d2 - n2, 0.0)) / mean)
        out[f"vs_off_{key}_raw"] = float(np.sqrt(d2) / mean)
        out[f"vs_off_{key}_noise"] = float(np.sqrt(n2) / mean)
        # two standard deviations of d2 - n2 for independent voxels: d2 is a mean of nvox squared
        # normal differences (variance 2 n^4 / nvox), n2 one of 8-replicate variances (2 n^4 / (7 nvox))
        sd = np.sqrt(2.0 / nvox * (1.0 + 1.0 / 7.0)) * n2
        out[f"vs_off_{key}_bound"] = float(np.sqrt(max(d2 - n2, 0.0) + 2.0 * sd) / mean)
    out["vs_off_mean"] = float(on["L0"][valid].mean() / mean - 1.0)
    return out


def _grids(folder: Path, stage: Path, samples: int, cache: int) -> dict:
    """The grids of the bake bake_row wrote for (stage, samples, cache)."""
    vdbs = sorted(folder.glob(f"{stage.stem}_{samples}_{cache}.*.vdb"))
    return vdb.read(str(vdbs[0]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="*", default=["cornell", "courtyard", "window room"])
    ap.add_argument("--samples", type=int, default=512, help="samples of the cache on / off pair")
    ap.add_argument("--high", type=int, default=8192, help="samples of the bias bake (cache on)")
    ap.add_argument(
        "--high-off",
        action="store_true",
        help="also bake --high with the cache off: the cache's bias against whole paths, our own "
        "unbiased estimator, without the two renderers' model differences",
    )
    ap.add_argument("--out", default=str(OUT), help="where the results go (default bench/cache_bias.json)")
    args = ap.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        table = scenes(folder)
        for name in args.scenes:
            stage, ref_path = table[name]
            ref = dict(np.load(ref_path))
            rows = [
                bake_row(stage, ref, args.samples, False, folder),
                bake_row(stage, ref, args.samples, True, folder),
                bake_row(stage, ref, args.high, True, folder),
            ]
            if args.high_off:
                rows.append(bake_row(stage, ref, args.high, False, folder))
            off, on, high = rows[:3]
            gain = (off["cpu"] * off["error_L0"] ** 2) / max(on["cpu"] * on["error_L0"] ** 2, 1e-300)
            gain_est = (off["cpu"] * off["estimated_L0"] ** 2) / (on["cpu"] * on["estimated_L0"] ** 2)
            results[name] = {
                "rows": rows,
                "gain": gain,
                "gain_estimated": gain_est,
                "bias_L0": high["excess_L0"],
                "bias_L1": high["excess_L1"],
                "mean_bias": high["mean_bias"],
            }
            if args.high_off:
                results[name].update(on_vs_off(folder, stage, args.high))
            print(f"{name}: {json.dumps(results[name])}", flush=True)
    print()
    print(
        "| scene | cache | samples | cpu s | error L0 | error L1 | estimated L0 | estimated L1 | est/meas L0 "
        "| excess L0 | excess L1 | mean bias |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, res in results.items():
        for r in res["rows"]:
            ratio = r["estimated_L0"] / r["error_L0"] if r["error_L0"] > 0 else float("inf")
            print(
                f"| {name} | {'on' if r['cache'] else 'off'} | {r['samples']} | {r['cpu']:.1f} | "
                f"{100 * r['error_L0']:.3f}% | {100 * r['error_L1']:.3f}% | {100 * r['estimated_L0']:.3f}% | "
                f"{100 * r['estimated_L1']:.3f}% | {ratio:.2f} | {100 * r['excess_L0']:.3f}% | "
                f"{100 * r['excess_L1']:.3f}% | {100 * r['mean_bias']:+.3f}% |"
            )
    print()
    print(
        "| scene | bias L0 (cache on, high) | bias L1 | mean bias | reference noise | speed gain at equal error "
        "(measured / estimated) |"
    )
    print("|---|---|---|---|---|---|")
    for name, res in results.items():
        print(
            f"| {name} | {100 * res['bias_L0']:.3f}% | {100 * res['bias_L1']:.3f}% | {100 * res['mean_bias']:+.3f}% | "
            f"{100 * res['rows'][0]['reference_noise']:.3f}% | {res['gain']:.1f}x / {res['gain_estimated']:.1f}x |"
        )
    if args.high_off:
        print()
        print(
            "| scene | cache on vs off at --high: RMS L0 / L1 (both bakes' noise removed) | raw RMS L0 | "
            "their noise L0 | bound L0 / L1 (2 sd) | mean |"
        )
        print("|---|---|---|---|---|---|")
        for name, res in results.items():
            print(
                f"| {name} | {100 * res['vs_off_L0']:.3f}% / {100 * res['vs_off_L1']:.3f}% | "
                f"{100 * res['vs_off_L0_raw']:.3f}% | {100 * res['vs_off_L0_noise']:.3f}% | "
                f"{100 * res['vs_off_L0_bound']:.3f}% / {100 * res['vs_off_L1_bound']:.3f}% | "
                f"{100 * res['vs_off_mean']:+.3f}% |"
            )
    Path(args.out).write_text(json.dumps({"samples": args.samples, "high": args.high, "scenes": results}, indent=1))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
