"""What a runtime shows against what the atlas costs: uniform grids against lighting layouts.

    .venv/bin/python bench/runtime_error.py                        # hall, cornell, window room
    .venv/bin/python bench/runtime_error.py --scenes hall --grids 0.5 1 2 --budgets 0.25 0.5 --plot docs/runtime_error.png

With --budgets, each scene is also baked with resolutionMode "lighting" (pipeline/resolution.py:
a pilot at the scene's own grid, then a coarse grid and generated child volumes) at voxel budgets
of those fractions of the scene's own grid; their atlas texels count every child's island.

Per scene, the volume is baked at several uniform resolutions (the scene's own grid scaled by
each --grids factor) and at a reference grid (--reference x finer, more samples); then
`usdlightvol.evaluate` (E(n)/pi, as a shader computes it) is read at --points random points in
the volume, away from geometry, with random normals.  The error is per point and relative with
a floor, |E - E_ref| / max(|E_ref|, 0.05 mean |E_ref|) (luminance), its mean and 95th
percentile (../shared/reference/resolution.md: a plain RMS is carried by the few points beside
a small bright light); the cost is atlas texels with the one-voxel padding, (rx+2)(ry+2)(rz+2).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdLux

import usdlightvol
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.author import cube, material, mesh, new_stage, place, quad, volume

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
LUMA = np.array([0.2126, 0.7152, 0.0722])
FLOOR = 0.05  # the relative error's floor, as a fraction of the mean |E_ref|


def hall(folder: Path) -> Path:
    """Issue 25's hall: 16 m x 3 m x 3 m, a small bright lamp and a crate at one end, a dim
    ceiling panel at the other; one volume over it at 48 x 9 x 9."""
    st = new_stage(str(folder / "hall.usda"))
    grey = material(st, "/Hall/Looks/Grey", (0.6, 0.6, 0.6))
    panel = material(st, "/Hall/Looks/Panel", (0.0, 0.0, 0.0), (0.4, 0.4, 0.4))
    st.DefinePrim("/Hall", "Xform")
    p = [(x, y, z) for z in (-1.5, 1.5) for y in (0, 3) for x in (-8, 8)]
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]  # inward
    mesh(st, "/Hall/Shell", p, faces, grey)
    cube(st, "/Hall/Crate", centre=(5.5, 0.4, 0.3), size=0.8, mat=grey)
    quad(st, "/Hall/Panel", (-6.0, 2.99, 0.0), 0.5, 1, False, panel)
    lamp = UsdLux.SphereLight.Define(st, "/Hall/Lamp")
    lamp.CreateRadiusAttr(0.05)
    lamp.CreateIntensityAttr(400.0)
    place(lamp, (6.5, 1.2, -0.5))
    volume(st, "/Hall/Volume", centre=(0, 1.5, 0), size=(15.8, 2.9, 2.9), resolution=(48, 9, 9))
    st.SetDefaultPrim(st.GetPrimAtPath("/Hall"))
    st.GetRootLayer().Save()
    return folder / "hall.usda"


def cornell(folder: Path) -> Path:
    dst = folder / "cornell.usda"
    shutil.copy(ROOT / "samples" / "cornell" / "cornell.usda", dst)
    st = Usd.Stage.Open(str(dst))
    prim = next(p for p in st.Traverse() if p.HasAPI("LightVolumeAPI"))
    prim.GetAttribute("lightVolume:adaptiveResolution").Set(False)
    prim.CreateAttribute("lightVolume:resolution", _int3()).Set(Gf.Vec3i(16, 16, 16))
    st.GetRootLayer().Save()
    return dst


def window(folder: Path) -> Path:
    import window_room

    return window_room.make_stage(folder)


def courtyard(folder: Path) -> Path:
    """The bundled courtyard sample (a sky, a sun, walls), its volume at its own grid."""
    dst = folder / "courtyard.usda"
    shutil.copy(ROOT / "samples" / "courtyard" / "courtyard.usda", dst)
    return dst


ASSET_CACHE = Path("/work/assets-cache")  # usd-wg/assets, extracted (bench/assets.py --cache)
SHADER_BALL = "full_assets/StandardShaderBall/standard_shader_ball_scene.usda"


def shader_ball(folder: Path) -> Path:
    """A real asset: the USD working group's standard shader ball under bench/assets.py's sun,
    one volume over its bounds at 16^3 (a layer over the untouched asset)."""
    import assets
    from pxr import Sdf, UsdGeom

    src = ASSET_CACHE / SHADER_BALL
    if not src.is_file():
        raise SystemExit(f"{src}: not found; extract usd-wg/assets there (bench/assets.py --cache)")
    asset = Usd.Stage.Open(str(src))
    box = (
        UsdGeom.BBoxCache(Usd.TimeCode.Default(), [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
        .ComputeWorldBound(asset.GetPseudoRoot())
        .ComputeAlignedRange()
    )
    lo, hi = np.array(box.GetMin()), np.array(box.GetMax())
    path = folder / "shader_ball.usda"
    layer = Sdf.Layer.CreateNew(str(path))
    layer.subLayerPaths.append(str(src))
    for key in ("metersPerUnit", "upAxis"):
        if asset.GetRootLayer().pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, asset.GetRootLayer().pseudoRoot.GetInfo(key))
    layer.Save()
    st = Usd.Stage.Open(str(path))
    volume(
        st,
        "/BenchVolume",
        centre=tuple((lo + hi) / 2),
        size=tuple(np.maximum(1.02 * (hi - lo), 1e-3)),
        resolution=(16, 16, 16),
    )
    if not any(p.HasAPI(UsdLux.LightAPI) for p in asset.Traverse()):
        assets.add_sun(st)
    st.GetRootLayer().Save()
    return path


def _int3():
    from pxr import Sdf

    return Sdf.ValueTypeNames.Int3


SCENES = {"hall": hall, "cornell": cornell, "window": window, "courtyard": courtyard, "shader-ball": shader_ball}


def _volume_prim(st: Usd.Stage) -> Usd.Prim:
    return next(p for p in st.Traverse() if p.HasAPI("LightVolumeAPI"))


def _set_grid(src: Path, res: tuple[int, int, int]) -> None:
    st = Usd.Stage.Open(str(src))
    prim = _volume_prim(st)
    a = prim.GetAttribute("lightVolume:adaptiveResolution")
    if a:
        a.Set(False)
    prim.CreateAttribute("lightVolume:resolution", _int3()).Set(Gf.Vec3i(*res))
    st.GetRootLayer().Save()


def _points(src: Path, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n random points in the volume's box, at least 2% of its diagonal from any surface and
    outside geometry (most directions meet front faces), and random unit normals."""
    st = Usd.Stage.Open(str(src))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    vol = scene.volumes[0]
    rng = np.random.default_rng(seed)
    diag = float(np.linalg.norm(np.linalg.norm(vol.world[:3, :3], axis=1)))
    dirs = rng.normal(size=(32, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = []
    while sum(len(o) for o in out) < n:
        local = rng.uniform(-0.5, 0.5, (4 * n, 3))
        world = local @ vol.world[:3, :3] + vol.world[3, :3]
        o = np.repeat(world - scene.origin, len(dirs), axis=0)
        d = np.tile(dirs, (len(world), 1))
        h = tracer.closest(o, d)
        t = np.where(h.hit, h.t, np.inf).reshape(len(world), -1)
        tri = np.where(h.hit, h.prim, 0)
        back = (h.hit & (np.einsum("ij,ij->i", scene.normals()[tri], d) > 0)).reshape(len(world), -1)
        ok = (t.min(axis=1) > 0.02 * diag) & (back.mean(axis=1) < 0.1)
        out.append(world[ok])
    pts = np.concatenate(out)[:n]
    normals = rng.normal(size=(n, 3))
    return pts, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _bake(
    src: Path, res: tuple[int, int, int], samples: int, out: Path, budget: int | None = None
) -> tuple[float, int]:
    """Bake at grid res (with a budget: the pilot's grid of a lighting layout); (seconds, atlas
    texels with padding, every volume's island)."""
    _set_grid(src, res)
    t0 = time.perf_counter()
    lighting = {} if budget is None else {"resolution_mode": "lighting", "voxel_budget": budget}
    r = usdlightvol.bake(str(src), output=str(out), samples=samples, force=True, probes=False, **lighting)
    return time.perf_counter() - t0, sum(int(np.prod(np.add(v.resolution, 2))) for v in r.volumes)


def errors(E: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(mean, 95th percentile) of the per-point relative error of luminance with the floor."""
    e, r = E @ LUMA, ref @ LUMA
    rel = np.abs(e - r) / np.maximum(np.abs(r), FLOOR * np.abs(r).mean())
    return float(rel.mean()), float(np.percentile(rel, 95))


def run(
    name: str,
    grids: list[float],
    samples: int,
    reference: float,
    ref_samples: int,
    npts: int,
    budgets: list[float] = (),
) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        src = SCENES[name](folder)
        base = read_scene(Usd.Stage.Open(str(src))).volumes[0].resolution
        pts, nrm = _points(src, npts, 7)
        ref_res = tuple(max(1, round(r * reference)) for r in base)
        secs, _ = _bake(src, ref_res, ref_samples, folder / "ref.usda")
        ref = usdlightvol.evaluate(str(folder / "ref.usda"), pts, nrm)
        print(f"{name}: reference {ref_res} at {ref_samples} samples ({secs:.0f} s)", file=sys.stderr, flush=True)
        for g in grids:
            res = tuple(max(1, round(r * g)) for r in base)
            secs, texels = _bake(src, res, samples, folder / f"g{g}.usda")
            mean, p95 = errors(usdlightvol.evaluate(str(folder / f"g{g}.usda"), pts, nrm), ref)
            rows.append(
                {
                    "scene": name,
                    "mode": "uniform",
                    "grid": res,
                    "voxels": int(np.prod(res)),
                    "texels": texels,
                    "mean": mean,
                    "p95": p95,
                    "seconds": secs,
                }
            )
            print(f"  {res}: mean {mean:.2%}", file=sys.stderr, flush=True)
        for b in budgets:
            budget = max(8, int(b * np.prod(base)))
            out = folder / f"b{b}.usda"
            secs, texels = _bake(src, base, samples, out, budget)
            mean, p95 = errors(usdlightvol.evaluate(str(out), pts, nrm), ref)
            st = Usd.Stage.Open(str(out))
            vols = [p for p in st.Traverse() if p.HasAPI("LightVolumeAPI")]
            voxels = sum(int(np.prod(p.GetAttribute("lightVolume:bakedResolution").Get())) for p in vols)
            parent = tuple(_volume_prim(st).GetAttribute("lightVolume:bakedResolution").Get())
            rows.append(
                {
                    "scene": name,
                    "mode": f"lighting, budget {budget}",
                    "grid": parent,
                    "children": len(vols) - 1,
                    "voxels": voxels,
                    "texels": texels,
                    "mean": mean,
                    "p95": p95,
                    "seconds": secs,
                }
            )
            print(f"  lighting {budget}: {parent} + {len(vols) - 1}: mean {mean:.2%}", file=sys.stderr, flush=True)
    return rows


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for i, name in enumerate(dict.fromkeys(r["scene"] for r in rows)):
        colour = f"C{i}"
        for mode, style in (("uniform", "o-"), ("lighting", "s--")):
            rs = sorted(
                (r for r in rows if r["scene"] == name and r["mode"].startswith(mode)), key=lambda r: r["texels"]
            )
            if rs:
                ax.loglog(
                    [r["texels"] for r in rs],
                    [100 * r["mean"] for r in rs],
                    style,
                    color=colour,
                    label=f"{name}, {mode}",
                )
    ax.set_xlabel("atlas texels (padding included)")
    ax.set_ylabel("runtime error, mean per point (%)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["hall", "cornell", "window"], choices=list(SCENES))
    ap.add_argument("--grids", type=float, nargs="+", default=[0.5, 0.75, 1.0, 1.5])
    ap.add_argument("--samples", type=int, default=1024, help="samples per voxel of the measured bakes")
    ap.add_argument("--reference", type=float, default=2.0, help="the reference grid, x the scene's own")
    ap.add_argument("--reference-samples", type=int, default=2048)
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument(
        "--budgets",
        type=float,
        nargs="*",
        default=[0.125, 0.25, 0.5],
        help="lighting layouts, x the scene's own voxels",
    )
    ap.add_argument("--plot", metavar="PNG")
    args = ap.parse_args()
    rows = []
    for name in args.scenes:
        rows += run(name, args.grids, args.samples, args.reference, args.reference_samples, args.points, args.budgets)
    print("| scene | layout | grid (+ children) | voxels | atlas texels | mean error | 95th percentile | bake s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        g = "x".join(map(str, r["grid"])) + (f" + {r['children']}" if r.get("children") else "")
        print(
            f"| {r['scene']} | {r['mode']} | {g} | {r['voxels']} | {r['texels']} | {r['mean']:.2%} | {r['p95']:.2%} | "
            f"{r['seconds']:.1f} |"
        )
    if args.plot:
        plot(rows, Path(args.plot))


if __name__ == "__main__":
    main()
