"""Mitsuba 3's own estimator at probe points, for speed against error (bench/run.py).

    bench/.venv-mitsuba/bin/python bench/mitsuba_peer.py STAGE --points p.npy --spp 256 --out m.npz

Runs in the Mitsuba venv (bench/setup_mitsuba.sh) and reads the stage with mitsuba_ref.py's
USD conversion (meshes, UsdLux lights as non-occluding emitters), except that a DomeLight with
a lat-long texture becomes Mitsuba's `envmap` emitter (which interpolates texels bilinearly; the texel layout
of usdlightvol/lights/dome.py: u = 0 at -Z, 0.25 at +X, the top row +Y, which is Mitsuba's envmap
frame unchanged).  Per point, with the L1 SH convention of mitsuba_ref.py (L0 = E[X],
L1 = 2 E[X w], X = L / (4 pi pdf)), the incident radiance is split in two and each part is
estimated by Mitsuba itself:

- direct emission of every emitter: `light_spp` samples of `Scene.sample_emitter_direction`
  per point (Mitsuba's emitter sampling: it picks an emitter, and samples an envmap by its
  own importance distribution), visibility by `ray_test` against the geometry only (UsdLux
  lights do not occlude);
- everything else: `spp` uniform directions; Mitsuba finds the first geometry hit, and its
  `path` integrator (emitter sampling with MIS at every surface, Russian roulette) is started
  just short of it; a ray that meets no geometry adds nothing here (its emitters are in the
  direct part).
Same expectation as mitsuba_ref.py's `split` method, with Mitsuba's sampling of the emitters
instead of a loop over them.  Scenes with emissive meshes are refused (they would be counted
by both parts).  Writes L0, L1, their standard errors (float64 sums), seconds (whole call
after the import) and trace_seconds.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import mitsuba_ref as R
import numpy as np
from pxr import Usd, UsdLux


def dome_texture(stage: Usd.Stage) -> tuple[str, np.ndarray] | None:
    """(texture file, radiance scale) of the stage's textured DomeLight, or None."""
    for prim in stage.Traverse():
        if prim.IsA(UsdLux.DomeLight):
            tex = UsdLux.DomeLight(prim).GetTextureFileAttr().Get()
            if tex is not None and tex.resolvedPath:
                return tex.resolvedPath, R.light_radiance(prim)
    return None


def build(stage_path: str):
    """(full scene, geometry-only scene) for the peer estimator."""
    mi = R.mitsuba()
    stage = Usd.Stage.Open(str(stage_path))
    desc = R.collect_scene(stage)
    if any(m.surface.emissive for m in desc.meshes):
        raise SystemExit(f"{stage_path}: emissive meshes are not supported by mitsuba_peer.py")
    geo = {"type": "scene"}
    for n, m in enumerate(desc.meshes):
        geo[f"mesh{n}"] = R.mi_mesh(f"mesh{n}", m.V, m.F, R.mi_bsdf(m.surface, m.double_sided), None)
    full = dict(geo)
    tex = dome_texture(stage)
    lights = [lt for lt in desc.lights if not (lt.kind == "dome" and tex is not None)]
    for n, lt in enumerate(lights):
        full[f"light{n}"] = R.mi_light(lt)
    if tex is not None:
        scale = float(np.mean(tex[1]))
        if not np.allclose(tex[1], scale):
            raise SystemExit(f"{stage_path}: a tinted textured DomeLight is not supported here")
        full["sky"] = {"type": "envmap", "filename": tex[0], "scale": scale}
    elif not any(lt.kind == "dome" for lt in desc.lights):
        full["void"] = {"type": "constant", "radiance": R.mi_rgb((0.0, 0.0, 0.0)), "sampling_weight": 0.0}
    return mi.load_dict(full), mi.load_dict(geo)


def estimate(
    stage_path: str, points: np.ndarray, spp: int, light_spp: int, seed: int = 0, chunk: int = 1 << 20
) -> dict:
    t0 = time.perf_counter()
    mi = R.mitsuba()
    import drjit as dr

    points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    n_pts = len(points)
    scene, geo = build(stage_path)
    integrator = mi.load_dict({"type": "path", "max_depth": -1, "hide_emitters": False})
    sampler = mi.load_dict({"type": "independent"})
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x9EE2]))
    t1 = time.perf_counter()
    # the rest: uniform directions, Mitsuba's path integrator from just short of the first hit
    acc = R.Accum(n_pts)
    total = n_pts * spp
    ck = int(min(chunk, max(total, 1)))
    for c, pid, n in R._chunks(total, ck, spp):
        d = R.uniform_sphere(rng, ck)
        p = points[pid]
        sampler.seed((int(seed) * 1000003 + c) & 0x7FFFFFFF, ck)
        pi = geo.ray_intersect_preliminary(R._ray(mi, p, d, diff=False))
        t = np.array(pi.t, np.float64)
        hit = np.array(pi.is_valid(), bool) & np.isfinite(t)
        t = np.where(hit, t, 0.0)
        hp = p + d * t[:, None]
        eps = np.minimum(t, np.maximum(1e-4 * t, 1e-5 * (1.0 + np.abs(hp).max(axis=1))))
        spec, _, _ = integrator.sample(scene, sampler, R._ray(mi, p + d * (t - eps)[:, None], d))
        x = np.array(spec, np.float64).reshape(3, ck).T
        x[~hit] = 0.0
        x, d, pid = x[:n], d[:n], pid[:n]
        x[~np.isfinite(x)] = 0.0
        acc.add(pid, x, d)
    L0, L1, var0, var1 = acc.result(spp)
    # direct emission: Mitsuba's emitter sampling at the point, geometry-only visibility
    lacc = R.Accum(n_pts)
    total = n_pts * light_spp
    ck = int(min(chunk, max(total, 1)))
    for _c, pid, n in R._chunks(total, ck, light_spp):
        p = np.ascontiguousarray(points[pid], np.float32)
        it = dr.zeros(mi.Interaction3f, ck)
        it.p = mi.Point3f(p[:, 0], p[:, 1], p[:, 2])
        u = rng.random((ck, 2)).astype(np.float32)
        ds, spec = scene.sample_emitter_direction(it, mi.Point2f(u[:, 0], u[:, 1]), False)
        w = np.array(ds.d, np.float64).reshape(3, ck).T
        dist = np.array(ds.dist, np.float64)
        x = np.array(spec, np.float64).reshape(3, ck).T / (4 * math.pi)
        live = (x.max(axis=1) > 0) & np.isfinite(x).all(axis=1)
        far = ~np.isfinite(dist) | (dist > 1e20)
        ray = R._ray(mi, p.astype(np.float64), w, maxt=np.where(far, 3e38, dist * (1.0 - 1e-4)), diff=False)
        blocked = np.array(geo.ray_test(ray), bool)
        x = np.where((live & ~blocked)[:, None], x, 0.0)
        lacc.add(pid[:n], x[:n], w[:n])
    l0, l1, v0, v1 = lacc.result(light_spp)
    t2 = time.perf_counter()
    return {
        "L0": L0 + l0,
        "L1": L1 + l1,
        "L0_stderr": np.sqrt(var0 + v0),
        "L1_stderr": np.sqrt(var1 + v1),
        "seconds": t2 - t0,
        "trace_seconds": t2 - t1,
        "spp": spp,
        "light_spp": light_spp,
        "points": points,
        "method": "peer (Mitsuba emitter sampling + path integrator)",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage")
    ap.add_argument("--points", required=True, help=".npy (N, 3) world points")
    ap.add_argument("--spp", type=int, default=256, help="path-integrator directions per point")
    ap.add_argument("--light-spp", type=int, default=None, help="emitter samples per point (default spp)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    res = estimate(a.stage, np.load(a.points), a.spp, a.light_spp or a.spp, a.seed)
    np.savez(a.out, **res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
