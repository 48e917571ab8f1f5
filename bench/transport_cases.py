"""Issue 10's light-transport cases at default settings (2048 samples per voxel), one table.

    .venv/bin/python bench/transport_cases.py            # the three cases of issue 10 (~1 minute here)
    .venv/bin/python bench/transport_cases.py hdri quad  # a subset
    .venv/bin/python bench/transport_cases.py lamps lamps-direct lamps-panels   # lamps, decomposed

- hdri: a lat-long DomeLight (2048 x 1024) with a 0.5-degree sun whose irradiance facing it is
  3x the sky's irradiance on a horizontal surface; 4^3 voxels, no geometry.  Reference: the
  texture integrated over its own texels (exact texel solid angles and first moments).
- quad: a 0.5 m emissive quad (a mesh, radiance 10) as the only light, 4^3 voxels below it.
  Reference: L0 and L1 by midpoint quadrature over the quad (400 x 400 points).
- lamps: 1024 small SphereLights (2 cm) on a 32 x 32 grid 2.5 m over a grey floor (8 x 8 m)
  against one lamp of the same total power at the grid's centre; 8 x 3 x 8 voxels.  Each bake's
  error is its own replicate estimate (RMS standard error relative to mean L0); the time to an
  equal error scales as time x error^2, so the figure is that product's ratio.  Each bake runs
  three times (same seed, same result) and the least CPU time counts (the machine is shared).
  lamps-direct: the same without the floor (the probes' direct light alone; the floor's share
  of error^2 and time is the difference); lamps-panels: with a checkerboard of 1 m panels at
  2.2 m hiding about half of the lamps from each probe (not a target; a check that the sampling
  holds up under occlusion); floor-picks: the floor's one-pick light estimate's relative
  variance per sample at random floor points, cell tables against the light tree (the ratio
  column is tree / tables).
Times are CPU seconds (all threads; the machine is shared).  Errors: RMS over voxels (and
channels, and axes for L1) relative to the reference's mean L0.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from pxr import Sdf, UsdLux

from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.author import material, new_stage, place, quad

ROOT = Path(__file__).resolve().parents[1]

SAMPLES = 2048  # the bake's default


def grid(centre, size, res):
    c, s, r = np.asarray(centre, float), np.asarray(size, float), np.asarray(res)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in r], indexing="ij"), -1).reshape(-1, 3)
    return c + ((ijk + 0.5) / r - 0.5) * s


def bake(stage, points, samples=SAMPLES):
    scene = read_scene(stage)
    tracer = Tracer(scene.vertices, scene.triangles)
    integ = ProbeIntegrator(scene, tracer, samples, 0)
    t0 = time.process_time()  # CPU seconds of all threads: fair on a shared machine
    res = integ.run(np.asarray(points) - scene.origin, "/probe")
    return res, time.process_time() - t0


def rms_errors(res, L0_ref, L1_ref):
    m = float(np.mean(L0_ref))
    e0 = float(np.sqrt(np.mean((res.L0 - L0_ref) ** 2)) / m)
    e1 = float(np.sqrt(np.mean((res.L1 - L1_ref) ** 2)) / m)
    return e0, e1


# --------------------------------------------------------------------------------------------
def latlong_texel_moments(h, w):
    """Per texel of an (h, w) lat-long map (usdlightvol's layout): solid angle (h, w) and the
    integral of the direction over it (h, w, 3), exactly."""
    lat = np.pi / 2 - np.arange(h + 1) / h * np.pi  # row edges, top first
    lon = np.pi - np.arange(w + 1) / w * 2 * np.pi  # column edges
    la0, la1 = lat[1:], lat[:-1]  # lower, upper
    lo0, lo1 = lon[1:], lon[:-1]
    dlon = (lo1 - lo0)[None, :]
    solid = (np.sin(la1) - np.sin(la0))[:, None] * dlon
    cc = ((la1 - la0) / 2 + (np.sin(2 * la1) - np.sin(2 * la0)) / 4)[:, None]  # int cos^2 dlat
    sc = ((np.sin(la1) ** 2 - np.sin(la0) ** 2) / 2)[:, None]  # int sin cos dlat
    mx = cc * (np.cos(lo0) - np.cos(lo1))[None, :]  # int cos lat sin lon * cos lat
    my = sc * dlon
    mz = cc * (np.sin(lo1) - np.sin(lo0))[None, :]
    return solid, np.stack([mx, my, mz], -1)


def case_hdri(tmp: Path):
    h, w = 1024, 2048
    solid, mom = latlong_texel_moments(h, w)
    lat = np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi
    lon = np.pi - (np.arange(w) + 0.5) / w * 2 * np.pi
    LAT, LON = np.meshgrid(lat, lon, indexing="ij")
    d = np.stack([np.cos(LAT) * np.sin(LON), np.sin(LAT), np.cos(LAT) * np.cos(LON)], -1)
    sky = np.where(LAT > 0, 0.6 + 0.4 * np.sin(LAT), 0.15)[..., None] * np.array([0.7, 0.85, 1.0])
    elev = np.radians(35)
    sun_dir = np.array([np.cos(elev) * np.sin(0.6), np.sin(elev), np.cos(elev) * np.cos(0.6)])
    in_sun = d @ sun_dir >= np.cos(np.radians(0.25))
    e_sky = float(((sky[..., 1] * solid) * np.maximum(d[..., 1], 0))[LAT > 0].sum())  # horizontal, green
    e_sun_per_L = float((solid * np.maximum(d @ sun_dir, 0))[in_sun].sum())
    img = sky.copy()
    img[in_sun] = 3.0 * e_sky / e_sun_per_L * np.array([1.0, 0.95, 0.85])
    path = tmp / "sky_sun.exr"
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(w, h, 3, oiio.FLOAT))
    out.write_image(img.astype(np.float32))
    out.close()
    img = img.astype(np.float32).astype(np.float64)
    L0_ref = (img * solid[..., None]).sum(axis=(0, 1)) / (4 * np.pi)
    L1_ref = np.einsum("hwc,hwk->ck", img, mom) / (2 * np.pi)
    st = new_stage(str(tmp / "hdri.usda"))
    dome = UsdLux.DomeLight.Define(st, "/Sky")
    dome.CreateTextureFileAttr(Sdf.AssetPath(str(path)))
    dome.CreateTextureFormatAttr("latlong")
    st.Save()
    pts = grid((0, 1, 0), (1, 1, 1), (4, 4, 4))
    res, secs = bake(st, pts)
    e0, e1 = rms_errors(res, L0_ref[None, :], L1_ref[None, :, :])
    return {
        "case": "HDRI + 0.5 deg sun (3x sky)",
        "voxels": len(pts),
        "seconds": secs,
        "L0 err": e0,
        "L1 err": e1,
        "target": 0.02,
    }


def case_quad(tmp: Path):
    Le, half, y = 10.0, 0.25, 1.5
    st = new_stage()
    quad(st, "/Glow", (0, y, 0), half, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (Le,) * 3))
    pts = grid((0, 0.25, 0), (2, 2, 2), (4, 4, 4))
    k = 400
    s = (np.arange(k) + 0.5) / k * 2 * half - half
    X, Z = np.meshgrid(s, s)
    q = np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], 1)
    dA = (2 * half / k) ** 2
    L0_ref = np.zeros((len(pts), 3))
    L1_ref = np.zeros((len(pts), 3, 3))
    for i, p in enumerate(pts):
        v = q - p
        r = np.linalg.norm(v, axis=1)
        wdir = v / r[:, None]
        cos_l = np.maximum(wdir[:, 1], 0.0)  # the quad faces -Y: seen from below
        dw = cos_l * dA / r**2
        L0_ref[i] = Le * dw.sum() / (4 * np.pi)
        L1_ref[i] = Le * (wdir * dw[:, None]).sum(0)[None, :] / (2 * np.pi)
    res, secs = bake(st, pts)
    e0, e1 = rms_errors(res, L0_ref, L1_ref)
    return {
        "case": "0.5 m emissive quad, only light",
        "voxels": len(pts),
        "seconds": secs,
        "L0 err": e0,
        "L1 err": e1,
        "target": 0.02,
    }


def lamps_stage(n_side: int, floor: bool = True, panels: bool = False):
    """The lamps scene: n_side^2 lamps of 2 cm over the 8 x 8 m floor (or no floor); with
    panels, a checkerboard of 1 m grey double-sided squares at 2.2 m (half the area) shades the
    volume from about half of each probe's lamps."""
    st = new_stage()
    if floor:
        quad(st, "/Floor", (0, 0, 0), 4.0, normal_axis=1, up=True, mat=material(st, "/G", (0.5,) * 3))
    if panels:
        grey = material(st, "/P", (0.5,) * 3)
        for i in range(8):
            for j in range(8):
                if (i + j) % 2 == 0:
                    quad(
                        st,
                        f"/Panels/P{i}_{j}",
                        (i - 3.5, 2.2, j - 3.5),
                        0.5,
                        normal_axis=1,
                        up=False,
                        mat=grey,
                        double_sided=True,
                    )
    total = 1024
    L = 2000.0 * total / (n_side * n_side)
    xs = (np.arange(n_side) + 0.5) / n_side * 8 - 4 if n_side > 1 else np.zeros(1)
    for i, x in enumerate(xs):
        for j, z in enumerate(xs):
            lamp = place(UsdLux.SphereLight.Define(st, f"/Lamps/L{i}_{j}"), translate=(x, 2.5, z))
            lamp.CreateRadiusAttr(0.02)
            lamp.CreateIntensityAttr(L)
    return st


def lamps_ratio(floor: bool = True, panels: bool = False, repeats: int = 3):
    """Both bakes of the lamps scene in one run, each the least CPU time of `repeats` (same seed,
    same result): ((lamps, seconds, error) for 1 and 1024 lamps, time x error^2 ratio)."""
    pts = grid((0, 1.0, 0), (8, 2, 8), (8, 3, 8))
    rows = []
    for n_side in (1, 32):
        stage = lamps_stage(n_side, floor, panels)
        runs = [bake(stage, pts) for _ in range(repeats)]
        res, secs = runs[0][0], min(r[1] for r in runs)
        m = float(np.mean(res.L0))
        err = max(float(np.sqrt(np.mean(res.se_L0**2))) / m, float(np.sqrt(np.mean(res.se_L1**2))) / m)
        rows.append((n_side * n_side, secs, err))
    (_, t1, e1), (_, tn, en) = rows
    return rows, (tn * en**2) / (t1 * e1**2) if e1 > 0 else float("nan")


def case_lamps(_tmp: Path, panels: bool = False):
    rows, ratio = lamps_ratio(True, panels)
    (_, t1, e1), (_, tn, en) = rows
    name = "1024 lamps vs 1, panels (equal error)" if panels else "1024 lamps vs 1 (time to equal error)"
    return {
        "case": name,
        "voxels": 192,
        "seconds": tn,
        "L0 err": en,
        "L1 err": float("nan"),
        "target": float("nan") if panels else 2.0,
        "ratio": ratio,
        "detail": f"1 lamp: {t1:.2f} s, est. error {e1:.5f}; 1024 lamps: {tn:.2f} s, est. error {en:.5f}; "
        f"time x error^2 ratio {ratio:.2f}" + ("" if panels else " (target <= 2)"),
    }


def case_lamps_parts(_tmp: Path):
    """The lamps case without its floor: what the probes' own light sampling costs and leaves
    (the floor's share is the full case's error^2 and time minus these)."""
    rows, ratio = lamps_ratio(False, False)
    (_, t1, e1), (_, tn, en) = rows
    ratio = ratio if min(e1, en) > 1e-5 else float("nan")  # both exact to rounding: no ratio to give
    return {
        "case": "  the same without the floor (direct only)",
        "voxels": 192,
        "seconds": tn,
        "L0 err": en,
        "L1 err": float("nan"),
        "target": float("nan"),
        "ratio": ratio,
        "detail": f"1 lamp: {t1:.2f} s, est. error {e1:.1e}; 1024 lamps: {tn:.2f} s, est. error {en:.1e} "
        "(the rest of the full case's error^2 and time is the floor's)",
    }


def case_floor_picks(_tmp: Path):
    """The floor's one-pick light estimate among the 1024 lamps: its relative variance per
    sample at 400 random floor points (4096 samples each), from the cell tables and from the
    light tree (what the floor's error owes to the pick, apart from where the paths land)."""
    from usdlightvol.transport import integrator as integrate

    stage = lamps_stage(32)
    scene = read_scene(stage)
    rng = np.random.default_rng(1)
    n, s = 400, 4096
    x = np.c_[rng.uniform(-4, 4, n), np.full(n, 1e-4), rng.uniform(-4, 4, n)] - scene.origin
    nrm = np.tile([0.0, 1.0, 0.0], (n * s, 1))
    u = rng.random((n * s, 3))
    out = {}
    for name, size in (("cell tables", integrate.surface_cell_size), ("light tree", lambda *a: None)):
        saved = integrate.surface_cell_size
        integrate.surface_cell_size = size
        try:
            integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 64, 0)
        finally:
            integrate.surface_cell_size = saved
        val, _ = integ.light_sample(np.repeat(x, s, axis=0), nrm, u, rng, np.full(n * s, -1))
        v = val[:, 1].reshape(n, s)
        out[name] = float(np.mean(v.var(axis=1) / v.mean(axis=1) ** 2))
    return {
        "case": "floor light picks among 1024 lamps",
        "voxels": n,
        "seconds": float("nan"),
        "L0 err": float("nan"),
        "L1 err": float("nan"),
        "target": float("nan"),
        "ratio": out["light tree"] / out["cell tables"],
        "detail": "relative variance per sample: cell tables {:.4f}, light tree {:.4f}".format(
            out["cell tables"], out["light tree"]
        ),
    }


CASES = {
    "hdri": case_hdri,
    "quad": case_quad,
    "lamps": case_lamps,
    "lamps-direct": case_lamps_parts,
    "lamps-panels": lambda tmp: case_lamps(tmp, panels=True),
    "floor-picks": case_floor_picks,
}
DEFAULT = ["hdri", "quad", "lamps"]


def main(argv):
    names = argv or DEFAULT
    with tempfile.TemporaryDirectory() as tmp:
        rows = [CASES[n](Path(tmp)) for n in names]
    print(f"{'case':42s} {'voxels':>6s} {'seconds':>8s} {'L0 err':>8s} {'L1 err':>8s}  target")
    for r in rows:
        if "ratio" in r:
            limit = f"(<= {r['target']})" if np.isfinite(r["target"]) else ""
            ratio = f"ratio {r['ratio']:.2f}" if np.isfinite(r["ratio"]) else "(no error to compare)"
            print(f"{r['case']:42s} {r['voxels']:6d} {r['seconds']:8.2f} {'':>8s} {'':>8s}  {ratio} {limit}")
            print("    " + r["detail"])
        else:
            print(
                f"{r['case']:42s} {r['voxels']:6d} {r['seconds']:8.1f} {100 * r['L0 err']:7.2f}% "
                f"{100 * r['L1 err']:7.2f}%  <= {100 * r['target']:.0f}%"
            )


if __name__ == "__main__":
    main(sys.argv[1:])
