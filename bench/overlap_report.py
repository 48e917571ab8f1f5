"""The overlap sample end to end: bake, pack, move the crate, export, evaluate in Python and GLSL.

    .venv/bin/python bench/overlap_report.py [--samples 512]     # about 30 s; writes build/overlap/

Prints the atlas fill ratio, the largest blending step along lines through the overlaps
(against the same line with hard edges), the moved crate's error against a re-bake with the
crate baked in its new place, and the GLSL (Mesa llvmpipe) difference from evaluate over
10,000 random points and normals, for each mode.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
from pathlib import Path

import numpy as np
from pxr import Usd, UsdGeom

import usdlightvol
from usdlightvol import sh
from usdlightvol.runtime import blend
from usdlightvol.runtime import export as runtime
from usdlightvol.runtime.evaluate import _atlas, runtime_volumes
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume

ROOT = Path(__file__).resolve().parents[1]


def _cli(*args):
    r = subprocess.run([str(ROOT / ".venv" / "bin" / "usdlightvol"), *args], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"usdlightvol {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()}")
    print("$ usdlightvol", " ".join(args))
    return r.stdout


def _line_jump(stage, start, end, steps):
    t = np.linspace(0.0, 1.0, steps)[:, None]
    v = usdlightvol.evaluate(stage, start + t * (end - start), (0.0, 1.0, 0.0))
    return float(np.abs(np.diff(v, axis=0)).max()), float(np.abs(v).mean())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=512)
    args = ap.parse_args()
    spec = importlib.util.spec_from_file_location("make_overlap", ROOT / "samples" / "overlap" / "make_overlap.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = ROOT / "build" / "overlap"
    out.mkdir(parents=True, exist_ok=True)
    src = ROOT / "samples" / "overlap" / "overlap.usda"
    lit = out / "lit.usda"
    _cli("bake", str(src), "-o", str(lit), "--samples", str(args.samples), "-q", "--json")
    packed = json.loads(_cli("pack", str(lit), "--json"))
    print(f"atlas {packed['atlas_size']}, fill ratio {100 * packed['fill_ratio']:.1f}%")

    # blending steps along lines through the overlaps (Room/Detail at Detail's faces)
    stage = Usd.Stage.Open(str(lit))
    lines = {
        "Room -> Detail (+x face)": ((0.6, 1.0, -1.2), (-0.6, 1.0, -1.2)),
        "Room -> Detail (+y face)": ((-1.2, 2.6, -1.1), (-1.2, 1.4, -1.1)),
        "Room -> Crate (-x face)": ((-0.1, 0.7, 1.0), (0.9, 0.7, 1.0)),
    }
    for name, (a, b) in lines.items():
        a, b = np.array(a), np.array(b)
        j1, mean = _line_jump(stage, a, b, 1201)
        j2, _ = _line_jump(stage, a, b, 2401)
        print(
            f"{name}: largest step {100 * j2 / mean:.3f}% of the mean at 0.5 mm spacing "
            f"({100 * j1 / mean:.3f}% at 1 mm: halves, so continuous)"
        )
    detail = stage.GetPrimAtPath("/Overlap/Detail")
    detail.GetAttribute(schema.SMOOTH_BLENDING).Set(0.0)
    jh, mean = _line_jump(stage, *map(np.array, lines["Room -> Detail (+x face)"]), 2401)
    print(f"the same line with a hard edge (smoothBlending 0): step {100 * jh / mean:.2f}% of the mean")

    # the crate moved after the bake against a bake with the crate in its new place
    mod.move_crate(str(lit))
    moved_src = out / "moved_src.usda"
    s2 = Usd.Stage.Open(str(src))
    s2.GetRootLayer().Export(str(moved_src))
    mod.move_crate(str(moved_src))
    _cli("bake", str(moved_src), "-o", str(out / "rebaked.usda"), "--samples", str(args.samples), "-q", "--json")
    moved, rebaked = Usd.Stage.Open(str(lit)), Usd.Stage.Open(str(out / "rebaked.usda"))
    prim = rebaked.GetPrimAtPath("/Overlap/Crate/Volume")
    world = np.array(UsdGeom.XformCache().GetLocalToWorldTransform(prim)).reshape(4, 4)
    res = tuple(prim.GetAttribute(schema.BAKED_RESOLUTION).Get())
    pts = LightVolume("/Overlap/Crate/Volume", world, res).centres_world()
    n = np.random.default_rng(0).normal(size=(len(pts), 3))
    want, got = usdlightvol.evaluate(rebaked, pts, n), usdlightvol.evaluate(moved, pts, n)
    err = [prim.GetAttribute(a).Get() for a in (schema.STAT_ERROR_L0, schema.STAT_ERROR_L1)]
    rms = np.sqrt(np.mean((got - want) ** 2)) / np.abs(want).mean()
    alone = []
    for st in (rebaked, moved):  # the crate volume's own data, rotated and moved
        vols, paths = runtime_volumes(st)
        crate = [v for v in vols if v.path == "/Overlap/Crate/Volume"]
        L0, L1 = blend.volume_sh(crate, [_atlas(p) for p in paths], pts)
        alone.append(sh.evaluate(L0, L1, n / np.linalg.norm(n, axis=1, keepdims=True)))
    rms_alone = np.sqrt(np.mean((alone[1] - alone[0]) ** 2)) / np.abs(alone[0]).mean()
    print(
        f"moved crate volume vs the crate volume re-baked in place, at its {len(pts)} voxel centres, random "
        f"normals: RMS {100 * rms_alone:.2f}% of the mean (estimated bake error {100 * err[0]:.2f}% L0 / "
        f"{100 * err[1]:.2f}% L1; the room's ceiling light does not move with it)"
    )
    print(f"  the whole stage there (Glow, additive, baked the crate's lamp at its old place): RMS {100 * rms:.1f}%")
    # the same with the ceiling light off: only light that moves with the crate is left
    dark = []
    for name, move in (("dark_a", False), ("dark_b", True)):
        s = Usd.Stage.Open(str(src))
        s.GetPrimAtPath("/Overlap/Lights/Ceiling").SetActive(False)
        s.GetRootLayer().Export(str(out / f"{name}.usda"))
        if move:
            mod.move_crate(str(out / f"{name}.usda"))
        _cli(
            "bake",
            str(out / f"{name}.usda"),
            "-o",
            str(out / f"{name}_lit.usda"),
            "--samples",
            str(args.samples),
            "-q",
            "--json",
        )
        dark.append(Usd.Stage.Open(str(out / f"{name}_lit.usda")))
    mod.move_crate(str(out / "dark_a_lit.usda"))
    dark[0] = Usd.Stage.Open(str(out / "dark_a_lit.usda"))
    vals = []
    for st in dark:
        vols, paths = runtime_volumes(st)
        crate = [v for v in vols if v.path == "/Overlap/Crate/Volume"]
        L0, L1 = blend.volume_sh(crate, [_atlas(p) for p in paths], pts)
        vals.append(sh.evaluate(L0, L1, n / np.linalg.norm(n, axis=1, keepdims=True)))
    e2 = [
        dark[1].GetPrimAtPath("/Overlap/Crate/Volume").GetAttribute(a).Get()
        for a in (schema.STAT_ERROR_L0, schema.STAT_ERROR_L1)
    ]
    rms_dark = np.sqrt(np.mean((vals[0] - vals[1]) ** 2)) / np.abs(vals[1]).mean()
    print(
        f"  with the ceiling light off (only the crate's lamp): RMS {100 * rms_dark:.2f}% (estimated bake error "
        f"{100 * e2[0]:.2f}% L0 / {100 * e2[1]:.2f}% L1 per bake)"
    )

    # GLSL on llvmpipe against evaluate
    _cli("export-runtime", str(lit), "-o", str(out / "runtime.json"))
    import glsl

    rt = runtime.load(out / "runtime.json")
    ctx = glsl.context()
    rng = np.random.default_rng(7)
    P = rng.uniform([-2, 0, -2], [2, 3, 2], size=(10_000, 3))
    N = rng.normal(size=(10_000, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    for mode in ("linear", "geomerics", "zh3"):
        ref = usdlightvol.evaluate(str(lit), P, N, mode=mode)
        g = glsl.run_glsl(ctx, rt.data, rt.image, P, N, mode)
        rel = np.abs(g - ref).max(axis=1) / np.maximum(np.abs(ref).max(axis=1), 1e-6)
        rr = np.abs(rt.evaluate(P, N, mode) - ref).max()
        print(
            f"{mode}: GLSL ({ctx.info['GL_RENDERER']}) vs evaluate over 10,000 points: max relative "
            f"{rel.max():.2e}, mean {rel.mean():.2e}; export round trip max |diff| {rr:.1e}"
        )


if __name__ == "__main__":
    main()
