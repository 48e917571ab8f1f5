"""Bake the USD working group's public sample assets (github.com/usd-wg/assets), when fetched.

    python bench/assets.py [--cache /work/assets-cache] [--samples 16] [--res 8 16] [names...]
    python bench/assets.py --res 8 24 --pictures docs/assets     # + baked | path traced | difference

(fetch the repository, then extract it to --cache: `git --git-dir=<mirror> archive HEAD | tar x`,
or file by file where a snapshot lacks its largest blobs.)

Each asset is opened tolerantly; an override layer in a temporary folder sublayers it (the
asset's files stay untouched) and adds a LightVolumeAPI volume covering its bounds (fixed
resolution --res cubed), plus a DistantLight when the asset has no light; the bake writes a
new layer there.  Each
runs in its own process so that its peak memory (ru_maxrss) is its own.  Printed per asset:
read and bake seconds, peak memory, the bake's estimated relative error of L0, warnings and
what the read approximated or ignored; with --pictures, a PNG per asset and resolution (the
automatic preview camera: the baked volume as a runtime shows it beside a path-traced view) and
the RMS of their difference relative to the path-traced mean.  Assets that have not been fetched
are skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

ASSETS = {
    "shader-ball": "full_assets/StandardShaderBall/standard_shader_ball_scene.usda",
    "chess-set": "full_assets/OpenChessSet/chess_set.usda",
    "toy-car (sedan)": "full_assets/Vehicles/USD_Mini_Car_Kit/assets/vehicles/sedan/asset/sedanFullAsset.usda",
    "McUsd diorama": "full_assets/McUsd/McUsd.usda",
    "teapot": "full_assets/Teapot/Teapot.usd",
    "texture formats": "test_assets/TextureFileFormatTests/all_files.usda",
}


def add_sun(st, path: str = "/BenchSun"):
    """The sun added to an asset without lights: a DistantLight giving 3 lux-equivalent (E = 3,
    so E / pi ~= 0.95 on a surface facing it), from 60 degrees above the horizon.  normalize is
    on: without it `intensity` is the radiance of the 0.53-degree disc, and 3 of it gave about
    7e-4 of that irradiance (the assets baked almost unlit)."""
    from pxr import Gf, UsdGeom, UsdLux

    sun = UsdLux.DistantLight.Define(st, path)
    sun.CreateIntensityAttr(3.0)
    sun.CreateNormalizeAttr(True)
    UsdGeom.XformCommonAPI(sun).SetRotate(Gf.Vec3f(-60.0, 30.0, 0.0))
    return sun


def bake_one(path: str, samples: int, res: int, picture: str | None = None) -> dict:
    """Bake one asset at res^3 voxels; with `picture`, write its baked | path traced | difference
    PNG there (the automatic camera) and add the difference's relative RMS."""
    import numpy as np
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

    import usdlightvol
    from usdlightvol.scene.scene import read_scene
    from usdlightvol.usd.stage import open_stage

    t0 = time.perf_counter()
    asset = open_stage(path)
    box = (
        UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        .ComputeWorldBound(asset.GetPseudoRoot())
        .ComputeAlignedRange()
    )
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
    has_light = any(p.HasAPI(UsdLux.LightAPI) for p in asset.Traverse())
    # an override layer: the asset as a sublayer (untouched), with the volume (and a sun) over it
    work = tempfile.mkdtemp(prefix="bench-assets-")
    over_path = os.path.join(work, "override.usda")
    layer = Sdf.Layer.CreateNew(over_path)
    layer.subLayerPaths.append(os.path.abspath(path))
    root = asset.GetRootLayer().pseudoRoot
    for key in ("metersPerUnit", "upAxis"):
        if root.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, root.GetInfo(key))
    layer.Save()
    st = Usd.Stage.Open(over_path)
    with Usd.EditContext(st, layer):
        vol = UsdGeom.Xform.Define(st, "/BenchVolume")
        api = UsdGeom.XformCommonAPI(vol)
        api.SetTranslate(Gf.Vec3d(*((lo + hi) / 2)))
        api.SetScale(Gf.Vec3f(*np.maximum(1.02 * (hi - lo), 1e-3)))
        prim = vol.GetPrim()
        prim.AddAppliedSchema("LightVolumeAPI")
        prim.CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(False)
        prim.CreateAttribute("lightVolume:resolution", Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(res, res, res))
        added_light = not has_light
        if added_light:
            add_sun(st)
    layer.Save()
    scene = read_scene(st)
    t_read = time.perf_counter() - t0
    out = os.path.join(work, "baked.usda")
    t1 = time.perf_counter()
    result = usdlightvol.bake(st, output=out, samples=samples)
    t_bake = time.perf_counter() - t1
    v = result.volumes[0]
    rms = None
    if picture:
        from usdlightvol.views import preview

        r = preview.render_preview(out, size=(360, 270), reference=True, reference_samples=64)
        preview.side_by_side(picture, r["image"], r["reference"], r["mask"])
        rms = r["rms_denoised"]
    return {
        "read_s": t_read,
        "bake_s": t_bake,
        "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "triangles": int(len(scene.triangles)),
        "lights": len(scene.lights),
        "added_light": added_light,
        "voxels": v.voxels,
        "error_L0": float(v.error_L0),
        "mean_L0": [float(x) for x in v.mean_L0],
        "warnings": sorted(set(result.warnings)),
        "approximations": scene.approximations,
        "rms": rms,
    }


def slug(name: str) -> str:
    """A file name part of an asset's name: 'toy-car (sedan)' -> 'toy-car-sedan'."""
    return "-".join("".join(c if c.isalnum() else " " for c in name.lower()).split())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help=f"a subset of: {', '.join(ASSETS)}")
    ap.add_argument("--cache", default="/work/assets-cache", help="where usd-wg/assets was extracted")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--res", type=int, nargs="+", default=[8], help="voxels per axis (one row per value)")
    ap.add_argument("--pictures", metavar="DIR", help="write <asset>-<res>.png (baked | path traced | difference)")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--picture", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        try:
            print(json.dumps(bake_one(args.one, args.samples, args.res[0], args.picture)))
        except Exception as e:  # reported in the table, not a traceback
            print(json.dumps({"error": f"{type(e).__name__}: {e}"}))
        return 0
    rows = []
    if args.pictures:
        os.makedirs(args.pictures, exist_ok=True)
    for name in args.names or ASSETS:
        path = os.path.join(args.cache, ASSETS[name])
        if not os.path.exists(path):
            print(f"{name}: not fetched ({path}); skipped")
            continue
        for res in args.res:
            png = os.path.join(os.path.abspath(args.pictures), f"{slug(name)}-{res}.png") if args.pictures else None
            cmd = [sys.executable, __file__, "--one", path, "--samples", str(args.samples), "--res", str(res)]
            p = subprocess.run(cmd + (["--picture", png] if png else []), capture_output=True, text=True)
            lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
            r = json.loads(lines[-1]) if lines else {"error": (p.stderr.strip().splitlines() or ["no output"])[-1]}
            rows.append((f"{name} {res}^3", r))
            print(f"{name} {res}^3 done", file=sys.stderr, flush=True)
    from usdlightvol.views.report import text_table

    table = [
        ("asset", "read s", "bake s", "peak MiB", "triangles", "lights", "est. error L0", "preview rms", "warnings")
    ]
    for name, r in rows:
        if "error" in r:
            table.append((name, "-", "-", "-", "-", "-", "-", "-", r["error"][:80]))
            continue
        table.append(
            (
                name,
                f"{r['read_s']:.1f}",
                f"{r['bake_s']:.1f}",
                f"{r['peak_mib']:.0f}",
                r["triangles"],
                f"{r['lights']}{' (+sun)' if r['added_light'] else ''}",
                f"{r['error_L0']:.3f}",
                "-" if r.get("rms") is None else f"{r['rms']:.1%}",
                len(r["warnings"]),
            )
        )
    print("\n".join(text_table(table)))
    for name, r in rows:
        if "error" in r:
            continue
        print(f"\n{name}:")
        for a in r["approximations"]:
            print(f"  approximated  {a}")
        for w in r["warnings"][:12]:
            print(f"  warning       {w[:200]}")
        if len(r["warnings"]) > 12:
            print(f"  ... and {len(r['warnings']) - 12} more warnings")
    return 0


if __name__ == "__main__":
    sys.exit(main())
