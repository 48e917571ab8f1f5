"""Speed against error: usdlightvol, raw Embree and Mitsuba 3 on the Cornell sample and three
more scenes, one run.

    ./dev bench                 # Cornell 16^3, 32^3, 64^3; outdoor, many_lights, million (long)
    ./dev bench --quick         # Cornell 16^3 and 32^3, outdoor, many_lights; fewer settings (< 5 minutes)
    .venv/bin/python bench/run.py --scenes-only --scenes million --out m.json   # one scene alone

It prints tables and writes bench/results.json ({"cornell", "scenes", "cases"}) and
bench/error_vs_time.png (error against time; time against voxels x samples):
  - Cornell: the baker at several sample counts, and with one technique switched each
    (the bake's technique options: MIS -> light sampling alone,
    the radiance cache off, Sobol -> random, solid-angle -> area light sampling), one
    worker against two, and (16^3) the default adaptive bake: wall seconds, rays, rays/s,
    voxels x samples per second, estimated error, measured error; raw embreex throughput on the
    same scene (closest-hit and occlusion, all cores); Mitsuba 3 (llvm_ad_rgb, its own venv:
    bench/setup_mitsuba.sh) from the same voxel centres, projected to the same SH, at several
    sample counts.  Error = RMS over voxels outside geometry of (L0 and L1 separately) minus the
    reference, relative to the reference's mean L0; "error" is the larger of the two.  The
    reference is Mitsuba at many samples (bench/reference/cornell_<R>.npz, made once and
    cached); its own noise is subtracted in quadrature (`error`), the raw figure is kept as
    `error_raw`.
  - The scenes of bench/speed_scenes.py (an outdoor HDRI with a sun, 1024 SphereLights, and
    without --quick a 1M-triangle terrain with 16 volumes): the baker with the same technique
    rows and Mitsuba's own estimator (bench/mitsuba_peer.py: its emitter sampling, envmap
    importance sampling for the HDRI, its path integrator).  No converged reference: each
    estimator's own error estimate (RMS standard error relative to mean L0) gives the time to
    an equal error (time x error^2), and the two means are compared (RMS z-score ~ 1 when they
    agree within their noise).
  - Every table of thread scaling shows, beside 2 workers / 1, what ideal parallel work reached
    on the machine in the same run (`machine_threads_2_over_1`, 2.0 on two idle cores).
Then the other cases: the HDRI with a sun and the 1024 lamps (bench/transport_cases.py) and the
closed room of albedo 0.8 at default settings against its Mitsuba reference (bench/closed_room.py,
when bench/reference/closed_room_10.npz exists), and two biases where users look (about 30 s): the
dark room beside a lit one through a 2 cm wall with the cache (bench/cache_leak.py; exact 0) and
a bake to a target of 0.25 where light arrives by rare paths (bench/stopping_bias.py; against a
fixed-count reference).  The machine may be shared: compare rows of one run, as ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from measure import centres, cpu_now, errors, mitsuba, run_mitsuba
from pxr import Gf, Sdf, Usd

import usdlightvol
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.stage import open_stage

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "bench"
SAMPLE = ROOT / "samples" / "cornell" / "cornell.usda"
VOLUME = "/Cornell/LightVolume"
REF_SPP = {16: 65536, 32: 16384, 64: 1024}


def stage_at(res: int, folder: Path) -> Path:
    """A layer over the Cornell sample with the volume at res^3 voxels."""
    path = folder / f"cornell_{res}.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(os.path.relpath(SAMPLE, folder))
    stage = Usd.Stage.Open(layer)
    prim = stage.OverridePrim(VOLUME)
    prim.CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(False)
    prim.CreateAttribute("lightVolume:resolution", Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(res, res, res))
    layer.Save()
    return path


def reference(res: int, stage_path: Path, points: np.ndarray, quick: bool) -> dict:
    path = BENCH / "reference" / f"cornell_{res}.npz"
    if not path.exists():
        if quick:
            raise SystemExit(f"{path} is missing: run ./dev bench (without --quick) once to make it")
        print(f"making the reference {path.name} with Mitsuba at {REF_SPP[res]} spp (once)...", flush=True)
        path.parent.mkdir(exist_ok=True)
        mitsuba(stage_path, points, REF_SPP[res], 12345, path)
    ref = dict(np.load(path))
    if not np.allclose(ref["points"], points):
        raise SystemExit(f"{path} was made for other voxel centres; delete it and run again")
    return ref


def embree_throughput(stage_path: Path, n: int = 2_000_000) -> dict:
    """Raw embreex rays/s on random rays inside the scene's bounds, on all cores."""
    scene = read_scene(open_stage(str(stage_path)))
    tracer = Tracer(scene.vertices, scene.triangles)
    rng = np.random.default_rng(0)
    lo, hi = scene.vertices.min(0), scene.vertices.max(0)
    o = (lo + rng.random((n, 3)) * (hi - lo)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    far = np.full(n, 1e30, np.float32)
    threads = os.cpu_count() or 1
    out = {}
    for name, fn in (
        ("closest", lambda a, b, c: tracer._scene.run(a, b, output=True)),
        ("occluded", lambda a, b, c: tracer._scene.run(a, b, dists=c, query="OCCLUDED")),
    ):
        parts = np.array_split(np.arange(n), threads)
        fn(o[:1000], d[:1000], far[:1000])
        t0 = time.perf_counter()
        ths = [threading.Thread(target=fn, args=(o[p], d[p], far[p])) for p in parts]
        for t in ths:
            t.start()
        for t in ths:
            t.join()
        out[name] = n / (time.perf_counter() - t0)
    return out


def ours(stage_path: Path, ref: dict, setting: str, samples: int | None, folder: Path, **flags) -> dict:
    """One bake (samples None: the default adaptive settings); flags are BakeOptions fields and
    the module switch area_sampling."""
    result, wall = bake_once(stage_path, folder / f"o_{setting}.usda", samples, **flags)
    g = vdb.read(result.volumes[0].vdb_file)
    valid = g["validity"] > 0
    mean = float(ref["L0"][valid].mean())
    est0 = float(np.sqrt(np.mean(g["stderr"][valid] ** 2)) / mean)
    est1 = float(np.sqrt(np.mean(g["stderrL1"][valid] ** 2)) / mean)
    row = {
        "setting": setting,
        "samples": float(result.volumes[0].samples),
        "seconds": wall,
        "cpu_seconds": result.cpu_seconds,
        "voxel_samples_per_s": float(result.volumes[0].voxels * result.volumes[0].samples / wall),
        "trace_seconds": result.trace_seconds,
        "rays": int(result.rays),
        "rays_per_s": result.rays_per_second,
        "estimated_error_L0": est0,
        "estimated_error_L1": est1,
        "estimated_error": max(est0, est1),
    }
    row.update(errors(g["L0"], g["L1"], ref, valid))
    return row


def technique_rows(prefix: str, samples: int) -> list[tuple[str, int, dict]]:
    """Rows with one technique switched from its default each (bake options, options.TECHNIQUES),
    and one worker instead of two."""
    return [
        (f"{prefix}-no-mis", samples, {"mis": False}),
        (f"{prefix}-no-cache", samples, {"cache": False}),
        (f"{prefix}-1-thread", samples, {"threads": 1}),
    ]


def bake_once(stage_path: Path, out: Path, samples: int | None, **flags):
    """usdlightvol.bake with its options (technique switches included); area_sampling=True
    samples every rect light by area.  Returns (BakeResult, wall seconds)."""
    if flags.pop("area_sampling", False):
        flags["spherical_rect_min_solid_angle"] = 1e9  # sr: more than any rect subtends
    t0, c0 = time.perf_counter(), cpu_now()
    result = usdlightvol.bake(str(stage_path), output=str(out), samples=samples, force=True, **flags)
    result.cpu_seconds = cpu_now() - c0
    return result, time.perf_counter() - t0


def machine_scaling(seconds: float = 1.0) -> float:
    """2-thread / 1-thread throughput of ideal parallel work (a compiled loop that releases the
    interpreter lock) right now: what the machine lets two workers reach (2.0 on two idle cores)."""
    import numba

    @numba.njit(nogil=True)
    def spin(n):
        s = 0.0
        for i in range(n):
            s += (i % 7) * 0.5
        return s

    spin(10)
    n = 10_000_000
    t0 = time.perf_counter()
    spin(n)
    n = int(n * seconds / 2 / max(time.perf_counter() - t0, 1e-6))
    t0 = time.perf_counter()
    spin(n)
    one = time.perf_counter() - t0
    ths = [threading.Thread(target=spin, args=(n,)) for _ in range(2)]
    t0 = time.perf_counter()
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    return 2.0 * one / (time.perf_counter() - t0)


def time_to(rows: list[dict], target: float, key: str = "seconds") -> float | None:
    """Seconds to reach `target` error, log-log interpolated between measured settings."""
    pts = sorted((r["error"], r[key]) for r in rows if r["error"] > 0)
    for (e1, t1), (e2, t2) in zip(pts, pts[1:]):
        if e1 <= target <= e2:
            f = (np.log(target) - np.log(e1)) / (np.log(e2) - np.log(e1))
            return float(np.exp(np.log(t1) + f * (np.log(t2) - np.log(t1))))
    if pts and pts[0][0] <= target:
        return float(pts[0][1])
    if len(pts) >= 2:  # extrapolate along error ~ t^-1/2 from the most accurate point
        e, t = pts[0]
        return float(t * (e / target) ** 2)
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="16^3 and 32^3, fewer settings (< 5 minutes)")
    ap.add_argument("--resolutions", type=int, nargs="*", default=None)
    ap.add_argument("--no-mitsuba", action="store_true", help="skip the peer")
    ap.add_argument("--out", default=str(BENCH / "results.json"))
    ap.add_argument("--references-only", action="store_true", help="only make the missing references")
    ap.add_argument(
        "--scenes",
        nargs="*",
        choices=sorted(SCENES),
        default=None,
        help="the extra scenes to run (default: outdoor and many_lights with --quick, all without)",
    )
    ap.add_argument("--scenes-only", action="store_true", help="only the extra scenes (no Cornell, no other cases)")
    args = ap.parse_args(argv)
    names = (
        args.scenes
        if args.scenes is not None
        else (["outdoor", "many_lights"] if args.quick else ["outdoor", "many_lights", "million"])
    )
    if args.scenes_only:
        with tempfile.TemporaryDirectory() as tmp:
            scenes = [
                speed_case(name, Path(tmp), args.quick and name in ("outdoor", "many_lights"), not args.no_mitsuba)
                for name in names
            ]
        Path(args.out).write_text(json.dumps({"scenes": scenes}, indent=2))
        print(f"\nwrote {args.out}")
        print_scenes(scenes)
        return 0
    resolutions = args.resolutions or ([16, 32] if args.quick else [16, 32, 64])
    if args.references_only:
        with tempfile.TemporaryDirectory() as tmp:
            for res in resolutions:
                stage_path = stage_at(res, Path(tmp))
                reference(res, stage_path, centres(stage_path), quick=False)
        return 0
    extra = [("-random", {"qmc": False}), ("-area-light-sampling", {"area_sampling": True})]
    if args.quick:  # technique rows, s1024 and the default bake at 16^3 only (see below)
        settings = [("s64", 64, {}), ("s256", 256, {}), ("s1024", 1024, {})]
        settings += technique_rows("s256", 256) + [(f"s256{name}", 256, flags) for name, flags in extra]
        settings.append(("s1024-1-thread", 1024, {"threads": 1}))  # 32^3: workers at the 1% setting
        spps = [16, 64, 256]
    else:
        settings = [
            ("s64", 64, {}),
            ("s128", 128, {}),
            ("s256", 256, {}),
            ("s512", 512, {}),
            ("s1024", 1024, {}),
            ("s2048", 2048, {}),
        ]
        settings += technique_rows("s512", 512) + [(f"s512{name}", 512, flags) for name, flags in extra]
        spps = [16, 32, 64, 128, 256, 1024]
    settings.append(("default", None, {}))  # adaptive to 1% (16^3 only in --quick)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for res in resolutions:
            if res == 64 and args.quick:
                continue
            stage_path = stage_at(res, folder)
            points = centres(stage_path)
            ref = reference(res, stage_path, points, args.quick)
            emb = embree_throughput(stage_path)
            entry = {
                "scene": "samples/cornell/cornell.usda",
                "resolution": [res, res, res],
                "voxels": int(res**3),
                "reference": {"spp": int(ref["spp"]), "method": str(ref["method"])},
                "embree_rays_per_s": emb["closest"],
                "embree_occluded_rays_per_s": emb["occluded"],
                "ours": [],
                "mitsuba": [],
            }
            print(
                f"\n== Cornell {res}^3 ({res**3} voxels); raw embreex: closest {emb['closest'] / 1e6:.2f} M/s, "
                f"occluded {emb['occluded'] / 1e6:.2f} M/s",
                flush=True,
            )
            for name, samples, flags in settings:
                if res == 64 and (samples is None or samples > 256 or "-" in name):  # keep 64^3 affordable
                    continue
                if (
                    args.quick
                    and res > 16
                    and (
                        samples is None
                        or samples > 1024
                        or name == "s256-1-thread"
                        or ("-" in name and not name.endswith("-1-thread"))
                    )
                ):
                    continue  # 32^3 in --quick: s64, s256, s1024 (1% lies between: interpolated,
                    #                 not extrapolated) and s1024 on one worker (the bake that reaches 1%)
                if args.quick and res == 16 and name == "s1024-1-thread":
                    continue  # 16^3: one worker at s256
                row = ours(stage_path, ref, name, samples, folder, **flags)
                entry["ours"].append(row)
                print(
                    f"ours {name:26s} {row['seconds']:8.1f} s  {row['rays']:.3g} rays  "
                    f"{row['rays_per_s'] / 1e6:5.2f} M/s  est {100 * row['estimated_error']:5.2f}%  "
                    f"measured {100 * row['error']:5.2f}% (L0 {100 * row['error_L0']:.2f}, "
                    f"L1 {100 * row['error_L1']:.2f})",
                    flush=True,
                )
            if not args.no_mitsuba:
                valid = np.ones(len(points), bool)
                g = vdb.read(str(folder / f"o_{settings[0][0]}.{VOLUME.strip('/').replace('/', '_')}.vdb"))
                valid = g["validity"] > 0
                for spp in spps:
                    if res == 64 and spp > 128:
                        continue
                    m = mitsuba(stage_path, points, spp, 777 + spp, folder / f"mi_{res}_{spp}.npz", light_spp=spp)
                    row = {
                        "spp": spp,
                        "seconds": float(m["seconds"]),
                        "trace_seconds": float(m["trace_seconds"]),
                        "cpu_seconds": float(m["cpu_seconds"]),
                    }
                    row.update(errors(m["L0"], m["L1"], ref, valid))
                    entry["mitsuba"].append(row)
                    print(
                        f"mitsuba spp {spp:6d} {row['seconds']:8.1f} s  measured {100 * row['error']:5.2f}%", flush=True
                    )
            main_rows = [r for r in entry["ours"] if r["setting"].startswith("s") and "-" not in r["setting"]]
            entry["ratios"] = technique_ratios(entry["ours"])
            entry["ratios"]["machine_threads_2_over_1"] = machine_scaling()
            entry["ratios"].update(
                {
                    f"time_to_{t}pct": {
                        "ours": time_to(main_rows, t / 100),
                        "mitsuba": time_to(entry["mitsuba"], t / 100),
                    }
                    for t in (1, 3)
                }
            )
            entry["ratios"].update(
                {
                    f"cpu_time_to_{t}pct": {
                        "ours": time_to(main_rows, t / 100, "cpu_seconds"),
                        "mitsuba": time_to(entry["mitsuba"], t / 100, "cpu_seconds"),
                    }
                    for t in (1, 3)
                }
            )
            for t in (1, 3):
                for kind in ("time_to", "cpu_time_to"):
                    r = entry["ratios"][f"{kind}_{t}pct"]
                    if r["ours"] and r["mitsuba"]:
                        r["mitsuba_over_ours"] = r["mitsuba"] / r["ours"]
            best = max(main_rows, key=lambda r: r["rays_per_s"])
            entry["ratios"]["rays_per_s_over_embree"] = best["rays_per_s"] / emb["closest"]
            entry["ratios"]["estimated_over_measured"] = [
                r["estimated_error"] / r["error"] for r in entry["ours"] if r["error"] > 0
            ]
            results.append(entry)
        scenes = [
            speed_case(name, folder, args.quick and "quick" in SCENES[name], not args.no_mitsuba) for name in names
        ]
        cases = other_cases(folder)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"cornell": results, "scenes": scenes, "cases": cases}, indent=2))
    print(f"\nwrote {args.out}")
    print_table(results)
    print_scenes(scenes)
    print_cases(cases)
    plot(results, Path(args.out).with_name("error_vs_time.png"), scenes)
    return 0


def technique_ratios(rows: list[dict]) -> dict:
    """Per technique switched off: (time x error^2 off) / (time x error^2 on) at the same samples
    (> 1: the technique pays), and the thread scaling (1-thread seconds / 2-thread seconds)."""
    by = {r["setting"]: r for r in rows}
    out = {}
    for name, r in by.items():
        base = by.get(name.split("-")[0])
        if "-" not in name or base is None or not base["error"] > 0:
            continue
        tech = name.split("-", 1)[1]
        if tech == "1-thread":
            out["threads_2_over_1"] = r["seconds"] / base["seconds"]
        else:
            out[f"{tech}_cost_ratio"] = (r["seconds"] * r["error"] ** 2) / (base["seconds"] * base["error"] ** 2)
    return out


# the extra scenes (bench/speed_scenes.py): (builder arguments, our samples, Mitsuba peer spp) by mode
SCENES = {
    "outdoor": {
        "title": "outdoor: HDRI sky + 0.5 deg sun, ground and boxes",
        "quick": ({"res": 24}, 256, [64]),
        "full": ({"res": 32}, 1024, [64, 256]),
    },
    "many_lights": {
        "title": "1024 SphereLights over a floor with boxes",
        "quick": ({"res": 16}, 256, [64]),
        "full": ({"res": 16}, 1024, [64, 256]),
    },
    "million": {"title": "1.0M-triangle terrain, sun + sky, 16 volumes", "full": ({}, 256, [64])},
}


def volume_grids(result, folder: Path) -> dict:
    """All volumes' VDB grids of a bake, concatenated in stage order."""
    grids = [vdb.read(str(folder / Path(v.vdb_file).name)) for v in result.volumes]
    return {k: np.concatenate([g[k] for g in grids]) for k in ("L0", "L1", "stderr", "stderrL1", "validity")}


def own_errors(L0, se0, se1, valid) -> dict:
    """An estimator's own RMS standard errors of L0 and L1 over the valid points, relative to
    its mean L0."""
    mean = float(L0[valid].mean())
    e0 = float(np.sqrt(np.mean(se0[valid] ** 2)) / mean)
    e1 = float(np.sqrt(np.mean(se1[valid] ** 2)) / mean)
    return {"estimated_error_L0": e0, "estimated_error_L1": e1, "estimated_error": max(e0, e1)}


def peer(stage_path: Path, points: np.ndarray, spp: int, seed: int, out: Path) -> dict:
    """Mitsuba's own estimator (bench/mitsuba_peer.py: emitter sampling, envmap importance
    sampling, path integrator) from the points, spp directions and spp emitter samples each."""
    return run_mitsuba("mitsuba_peer.py", stage_path, points, spp, seed, out)


def speed_case(name: str, folder: Path, quick: bool, with_mitsuba: bool) -> dict:
    """One extra scene: our bake at its sample count, the same with each technique switched and
    on one worker, and Mitsuba's estimator; time to equal error from each one's own error
    estimate (time x error^2, as error ~ 1 / sqrt(samples)), and the two means' agreement."""
    import speed_scenes

    spec = SCENES[name]
    kwargs, samples, spps = spec["quick" if quick and "quick" in spec else "full"]
    sub = folder / name
    sub.mkdir(exist_ok=True)
    stage_path = getattr(speed_scenes, name)(sub, **kwargs)
    scene = read_scene(open_stage(str(stage_path)))
    points = np.concatenate([v.centres_world() for v in scene.volumes])
    entry = {
        "scene": name,
        "title": spec["title"],
        "voxels": int(len(points)),
        "volumes": len(scene.volumes),
        "triangles": int(len(scene.triangles)),
        "lights": len(scene.lights),
        "ours": [],
        "mitsuba": [],
    }
    print(
        f"\n== {spec['title']}: {len(points)} voxels in {len(scene.volumes)} volume(s), "
        f"{len(scene.triangles)} triangles, {len(scene.lights)} lights",
        flush=True,
    )
    main = None
    rows = (
        [(f"s{samples}", samples, {})]
        + technique_rows(f"s{samples}", samples)
        + [(f"s{samples // 4}", samples // 4, {})]
    )
    for setting, n, flags in rows:
        result, wall = bake_once(stage_path, sub / f"o_{setting}.usda", n, **flags)
        g = volume_grids(result, sub)
        valid = g["validity"] > 0
        row = {
            "setting": setting,
            "samples": float(result.samples),
            "seconds": wall,
            "cpu_seconds": result.cpu_seconds,
            "trace_seconds": result.trace_seconds,
            "rays": int(result.rays),
            "rays_per_s": result.rays_per_second,
            "voxel_samples_per_s": float(len(points) * result.samples / wall),
        }
        row.update(own_errors(g["L0"], g["stderr"], g["stderrL1"], valid))
        if main is None:
            main = g
        entry["ours"].append(row)
        print(
            f"ours {setting:26s} {wall:8.1f} s  {row['rays'] / 1e6:6.1f} M rays  {row['rays_per_s'] / 1e6:5.2f} M/s  "
            f"est {100 * row['estimated_error']:5.2f}% (L0 {100 * row['estimated_error_L0']:.2f}, "
            f"L1 {100 * row['estimated_error_L1']:.2f})",
            flush=True,
        )
    valid = main["validity"] > 0
    for spp in spps if with_mitsuba else []:
        m = peer(stage_path, points, spp, 4242 + spp, sub / f"peer_{spp}.npz")
        row = {
            "spp": spp,
            "seconds": float(m["seconds"]),
            "trace_seconds": float(m["trace_seconds"]),
            "cpu_seconds": float(m["cpu_seconds"]),
        }
        row.update(own_errors(m["L0"], m["L0_stderr"], m["L1_stderr"], valid))
        z = (main["L0"][valid] - m["L0"][valid]) / np.sqrt(main["stderr"][valid] ** 2 + m["L0_stderr"][valid] ** 2)
        row["agreement_z_rms"] = float(np.sqrt(np.mean(z**2)))  # ~1: the same means within the noise
        row["agreement_z_mean"] = float(np.mean(z))
        entry["mitsuba"].append(row)
        print(
            f"mitsuba peer spp {spp:5d}     {row['seconds']:8.1f} s  est {100 * row['estimated_error']:5.2f}% "
            f"(L0 {100 * row['estimated_error_L0']:.2f}, L1 {100 * row['estimated_error_L1']:.2f}); "
            f"ours - Mitsuba: RMS z {row['agreement_z_rms']:.2f}, mean z {row['agreement_z_mean']:+.2f}",
            flush=True,
        )
    base = entry["ours"][0]
    work = base["seconds"] * base["estimated_error"] ** 2
    q = {
        f"{r['setting'].split('-', 1)[1]}_cost_ratio": r["seconds"] * r["estimated_error"] ** 2 / work
        for r in entry["ours"][1:]
        if "-" in r["setting"] and not r["setting"].endswith("-1-thread")
    }
    one = [r for r in entry["ours"] if r["setting"].endswith("-1-thread")]
    if one:
        q["threads_2_over_1"] = one[0]["seconds"] / base["seconds"]
    if entry["mitsuba"]:
        best = min(r["seconds"] * r["estimated_error"] ** 2 for r in entry["mitsuba"])
        q["mitsuba_over_ours_equal_error"] = best / work
        best = min(r["cpu_seconds"] * r["estimated_error"] ** 2 for r in entry["mitsuba"])
        q["mitsuba_over_ours_equal_error_cpu"] = best / (base["cpu_seconds"] * base["estimated_error"] ** 2)
    q["machine_threads_2_over_1"] = machine_scaling()
    entry["ratios"] = q
    return entry


def print_scenes(scenes: list[dict]) -> None:
    print(
        "\n| scene | voxels (volumes) | triangles | what | setting | seconds | CPU s | rays/s | "
        "voxels x samples / s | est. error L0 / L1 | vs ours |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for e in scenes:
        head = f"| {e['scene']} | {e['voxels']} ({e['volumes']}) | {e['triangles']} "
        for o in e["ours"]:
            print(
                head + f"| usdlightvol | {o['setting']} | {o['seconds']:.1f} | {o['cpu_seconds']:.1f} | "
                f"{o['rays_per_s'] / 1e6:.2f} M | "
                f"{o['voxel_samples_per_s'] / 1e6:.2f} M | {100 * o['estimated_error_L0']:.2f}% / "
                f"{100 * o['estimated_error_L1']:.2f}% | |"
            )
        for m in e["mitsuba"]:
            print(
                head + f"| Mitsuba 3 (its emitter sampling + path) | {m['spp']} spp | {m['seconds']:.1f} | "
                f"{m['cpu_seconds']:.1f} | | | "
                f"{100 * m['estimated_error_L0']:.2f}% / {100 * m['estimated_error_L1']:.2f}% | "
                f"RMS z {m['agreement_z_rms']:.2f} |"
            )
    print(
        "\n| scene | Mitsuba time to equal error / ours (wall; CPU) | technique off: (time x error^2) off / on | "
        "2 workers / 1 (machine's own) |"
    )
    print("|---|---|---|---|")
    for e in scenes:
        q = e["ratios"]
        tech = ", ".join(f"{k[: -len('_cost_ratio')]} {v:.2f}x" for k, v in q.items() if k.endswith("_cost_ratio"))
        mit = (
            f"{q['mitsuba_over_ours_equal_error']:.1f}x; {q['mitsuba_over_ours_equal_error_cpu']:.1f}x"
            if "mitsuba_over_ours_equal_error" in q
            else ""
        )
        thr = f"{q.get('threads_2_over_1', float('nan')):.2f}x ({q['machine_threads_2_over_1']:.2f}x)"
        print(f"| {e['scene']} | {mit} | {tech} | {thr} |")


def other_cases(folder: Path) -> list[dict]:
    """HDRI with sun and the 1024 lamps (transport_cases.py), the closed room (closed_room.py),
    and the biases users see: light through a thin wall (cache_leak.py), a bake to a target on
    rare paths (stopping_bias.py)."""
    import cache_leak
    import closed_room
    import stopping_bias
    import transport_cases

    rows = [transport_cases.case_hdri(folder), transport_cases.case_lamps(folder)]
    rows += [cache_leak.case(), stopping_bias.case()]
    if closed_room.REFERENCE.exists():
        rows.append(closed_room.measure())
    else:
        print(f"(no {closed_room.REFERENCE.name}: run bench/closed_room.py --reference once)")
    return rows


def print_cases(cases: list[dict]) -> None:
    print("\n| case | voxels | seconds | samples | L0 error | L1 error | estimated | note |")
    print("|---|---|---|---|---|---|---|---|")
    for c in cases:
        if "bias" in c:
            print(
                f"| {c['case']} | {c['voxels']} | {c['seconds']:.1f} (CPU) | {c['samples']:.0f} | | | | {c['detail']} |"
            )
        elif "ratio" in c:
            print(f"| {c['case']} | {c['voxels']} | {c['seconds']:.1f} (CPU) | 2048 | | | | {c['detail']} |")
        elif "error_L0" in c:
            print(
                f"| {c['case']} ({c['setting']}) | {c['voxels']} | {c['seconds']:.1f} | {c['samples']:.0f} | "
                f"{100 * c['error_L0']:.2f}% | {100 * c['error_L1']:.2f}% | {100 * c['estimated_error']:.2f}% | "
                f"vs Mitsuba {c['reference']['spp']} spp, its noise removed |"
            )
        else:
            print(
                f"| {c['case']} | {c['voxels']} | {c['seconds']:.1f} (CPU) | 2048 | {100 * c['L0 err']:.2f}% | "
                f"{100 * c['L1 err']:.2f}% | | vs the texture's exact integral |"
            )


def print_table(results: list[dict]) -> None:
    print(
        "\n| res | what | setting | seconds | CPU s | rays/s | voxels x samples / s | est. error | "
        "measured error (L0 / L1) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for e in results:
        r = e["resolution"][0]
        print(
            f"| {r}^3 | embreex raw | closest / occluded | | | {e['embree_rays_per_s'] / 1e6:.2f} / "
            f"{e['embree_occluded_rays_per_s'] / 1e6:.2f} M | | | |"
        )
        for o in e["ours"]:
            label = o["setting"] if o["setting"] != "default" else f"default (adaptive 1%, {o['samples']:.0f} avg)"
            print(
                f"| {r}^3 | usdlightvol | {label} | {o['seconds']:.1f} | {o['cpu_seconds']:.1f} | "
                f"{o['rays_per_s'] / 1e6:.2f} M | "
                f"{o['voxel_samples_per_s'] / 1e6:.2f} M | "
                f"{100 * o['estimated_error']:.2f}% | {100 * o['error_L0']:.2f}% / {100 * o['error_L1']:.2f}% |"
            )
        for m in e["mitsuba"]:
            print(
                f"| {r}^3 | Mitsuba 3 | {m['spp']} spp | {m['seconds']:.1f} | {m['cpu_seconds']:.1f} | | | | "
                f"{100 * m['error_L0']:.2f}% / {100 * m['error_L1']:.2f}% |"
            )
    print(
        "\n| res | time to 1%: ours / Mitsuba (ratio) | the same in CPU seconds | time to 3%: ours / Mitsuba "
        "(ratio) | ours rays/s / embreex | 2 workers / 1 (machine's own) | estimated / measured error |"
    )
    print("|---|---|---|---|---|---|---|")
    for e in results:
        q = e["ratios"]

        def cell(k, q=q):
            v = q[k]
            if not v["ours"] or not v["mitsuba"]:
                return f"{v['ours'] or float('nan'):.1f} s / {v['mitsuba'] or float('nan'):.1f} s"
            return f"{v['ours']:.1f} s / {v['mitsuba']:.1f} s ({v['mitsuba_over_ours']:.1f}x)"

        ratios = q["estimated_over_measured"]
        print(
            f"| {e['resolution'][0]}^3 | {cell('time_to_1pct')} | {cell('cpu_time_to_1pct')} | {cell('time_to_3pct')} | "
            f"{100 * q['rays_per_s_over_embree']:.0f}% | {q.get('threads_2_over_1', float('nan')):.2f}x "
            f"({q['machine_threads_2_over_1']:.2f}x) | "
            f"{min(ratios):.2f} .. {max(ratios):.2f} |"
        )
    print("\n| res | technique off: (time x error^2) off / on at equal samples (> 1: the technique pays) |")
    print("|---|---|")
    for e in results:
        q = e["ratios"]
        cells = ", ".join(f"{k[: -len('_cost_ratio')]} {v:.2f}x" for k, v in q.items() if k.endswith("_cost_ratio"))
        print(f"| {e['resolution'][0]}^3 | {cells} |")


def plot(results: list[dict], path: Path, scenes: list[dict] = ()) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("(matplotlib not installed: no plot)")
        return
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.5))
    colours = {16: "tab:blue", 32: "tab:orange", 64: "tab:green"}
    for e in results:
        r = e["resolution"][0]
        rows = sorted(
            (o for o in e["ours"] if "-" not in o["setting"] and o["setting"].startswith("s")),
            key=lambda o: o["seconds"],
        )
        ax.loglog(
            [o["seconds"] for o in rows],
            [100 * o["error"] for o in rows],
            "o-",
            color=colours.get(r),
            label=f"usdlightvol {r}^3",
        )
        m = sorted(e["mitsuba"], key=lambda o: o["seconds"])
        if m:
            ax.loglog(
                [o["seconds"] for o in m],
                [100 * o["error"] for o in m],
                "s--",
                color=colours.get(r),
                alpha=0.6,
                label=f"Mitsuba 3 {r}^3",
            )
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.axhline(3.0, color="grey", lw=0.5)
    ax.set_xlabel("wall seconds (2 cores)")
    ax.set_ylabel("RMS error of L0/L1 vs reference (% of mean L0)")
    ax.set_title("Cornell sample: error against time")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    # time against voxels x samples: every default-technique row of the run
    groups = [(f"Cornell {e['resolution'][0]}^3", e["voxels"], e["ours"]) for e in results]
    groups += [(e["scene"], e["voxels"], e["ours"]) for e in scenes]
    for label, voxels, rows in groups:
        rows = sorted(
            (o for o in rows if "-" not in o["setting"] and o["setting"].startswith("s")), key=lambda o: o["samples"]
        )
        if rows:
            bx.loglog([voxels * o["samples"] for o in rows], [o["seconds"] for o in rows], "o-", label=label)
    bx.set_xlabel("voxels x samples")
    bx.set_ylabel("wall seconds (2 cores)")
    bx.set_title("bake time against voxels x samples")
    bx.legend(fontsize=8)
    bx.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    sys.exit(main())
