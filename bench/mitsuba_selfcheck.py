"""Self-checks of bench/mitsuba_ref.py against closed-form answers.

    bench/.venv-mitsuba/bin/python bench/mitsuba_selfcheck.py [--quick] [--json OUT]

Each check writes a tiny USD stage (pxr only) to a temporary folder, runs
``reference_sh`` on it and compares with an analytic value or a numpy
quadrature.  Prints one line per check and exits non-zero if a check that has
a tolerance fails.  ``--cornell`` adds the Cornell comparisons (split vs brute,
null vs opaque light shapes), which take a few minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import mitsuba_ref as R
import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

ROOT = Path(__file__).resolve().parent.parent
CORNELL = ROOT / "samples" / "cornell" / "cornell.usda"


# ----------------------------------------------------------------------------
# stage helpers
# ----------------------------------------------------------------------------


def new_stage(path: Path) -> Usd.Stage:
    """Empty Y-up metre stage with a /World default prim."""
    st = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(st, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(st, 1.0)
    st.SetDefaultPrim(UsdGeom.Xform.Define(st, "/World").GetPrim())
    return st


def material(st, path, diffuse, emissive=None):
    """A UsdPreviewSurface material."""
    mat = UsdShade.Material.Define(st, path)
    sh = UsdShade.Shader.Define(st, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive is not None:
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def mesh(st, path, points, faces, mat=None, double_sided=False, left_handed=False):
    """A polygon mesh, optionally bound to a material."""
    m = UsdGeom.Mesh.Define(st, path)
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in points])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateDoubleSidedAttr(bool(double_sided))
    if left_handed:
        m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    if mat is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    return m


def inward_cube(st, path, half, mat):
    """Closed cube [-half, half]^3 with inward-facing (counter-clockwise seen
    from inside) quads."""
    h = half
    P = [(x, y, z) for z in (-h, h) for y in (-h, h) for x in (-h, h)]
    outward = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return mesh(st, path, P, [f[::-1] for f in outward], mat)


def ground(st, path, size, mat, y=0.0):
    """Large single-sided quad in the plane y facing +Y."""
    s = size
    return mesh(st, path, [(-s, y, -s), (-s, y, s), (s, y, s), (s, y, -s)], [[0, 1, 2, 3]], mat)


def light_common(lt, intensity, color, exposure=0.0, normalize=False):
    """Set the UsdLux radiometric inputs."""
    lt.CreateIntensityAttr(float(intensity))
    lt.CreateColorAttr(Gf.Vec3f(*color))
    lt.CreateExposureAttr(float(exposure))
    lt.CreateNormalizeAttr(bool(normalize))
    return lt


# ----------------------------------------------------------------------------
# numpy quadrature of a planar light seen from a point
# ----------------------------------------------------------------------------


def quad_planar(p, centre, ax, ay, normal, shape, n=1500):
    """(Omega/(4pi), (1/2pi) integral w dw) of a one-sided planar light
    centre + s*ax + t*ay, s,t in [-1,1] (shape 'rect') or s^2+t^2<=1
    ('disk'), emitting towards ``normal``; midpoint rule, float64."""
    s = (np.arange(n) + 0.5) / n * 2 - 1
    S, T = np.meshgrid(s, s, indexing="ij")
    keep = np.ones_like(S, bool) if shape == "rect" else (S * S + T * T <= 1)
    q = centre + S[keep][:, None] * ax + T[keep][:, None] * ay
    dA = np.linalg.norm(np.cross(ax, ay)) * (2.0 / n) ** 2
    v = q - p
    d = np.linalg.norm(v, axis=1)
    w = v / d[:, None]
    cos_l = np.maximum(0.0, -(w @ normal))
    dw = cos_l * dA / d**2
    return dw.sum() / (4 * math.pi), (w * dw[:, None]).sum(axis=0) / (2 * math.pi)


# ----------------------------------------------------------------------------
# checks
# ----------------------------------------------------------------------------

RESULTS = []
SPP = {"split": 1 << 16, "brute": 1 << 22}


def run(path, pts, method, seed, **kw):
    """reference_sh with the per-method spp of this run (independent seeds)."""
    return R.reference_sh(
        str(path), pts, SPP[method], seed=seed + (1000 if method == "brute" else 0), method=method, **kw
    )


def report(name, res, i, want_L0, want_L1, tol=None, note=""):
    """Print/record check ``name`` for point i of RefSH ``res``.  Errors are
    relative to the largest expected L0 channel (absolute when it is zero);
    a check passes when every |error| <= max(tol, 4 standard errors)."""
    got_L0, got_L1 = res.L0[i], res.L1[i]
    s0, s1 = res.L0_stderr[i], res.L1_stderr[i]
    want_L0, want_L1 = np.asarray(want_L0, float), np.asarray(want_L1, float)
    scale = np.abs(want_L0).max()
    scale = scale if scale > 0 else 1.0
    d0, d1 = np.abs(got_L0 - want_L0) / scale, np.abs(got_L1 - want_L1) / scale
    e0, e1 = float(d0.max()), float(d1.max())
    floor = 1e-7 * scale  # float32 ray precision
    z = float(
        max(
            (np.abs(got_L0 - want_L0) / np.maximum(s0, floor)).max(),
            (np.abs(got_L1 - want_L1) / np.maximum(s1, floor)).max(),
        )
    )
    ok = None
    if tol is not None:
        ok = bool(np.all(d0 <= np.maximum(tol, 4 * s0 / scale)) and np.all(d1 <= np.maximum(tol, 4 * s1 / scale)))
    RESULTS.append(
        dict(
            name=name,
            L0=got_L0.tolist(),
            L0_expected=want_L0.tolist(),
            L1=got_L1.tolist(),
            L1_expected=want_L1.tolist(),
            rel_err_L0=e0,
            rel_err_L1=e1,
            L0_stderr_rel=float(s0.max() / scale),
            L1_stderr_rel=float(s1.max() / scale),
            max_abs_z=z,
            tol=tol,
            ok=ok,
            note=note,
            spp=res.spp,
            method=res.method,
        )
    )
    flag = "" if ok is None else ("PASS" if ok else "FAIL")
    print(
        f"{flag:4s} {name}: L0 {np.round(got_L0, 5)} (want {np.round(want_L0, 5)}) rel err L0 {e0:.1e} "
        f"L1 {e1:.1e}; stderr/L0 {s0.max() / scale:.1e}, L1 {s1.max() / scale:.1e}; max|z| {z:.1f} {note}",
        flush=True,
    )
    return ok


def check_furnace(tmp: Path):
    """(a) closed inward single-sided cube, Le = 1, albedo 0.5: L0 = 2 (with
    a LightVolumeAPI mesh inside that must be ignored)."""
    p = tmp / "furnace.usda"
    st = new_stage(p)
    inward_cube(st, "/World/Box", 1.0, material(st, "/World/M", (0.5, 0.5, 0.5), (1.0, 1.0, 1.0)))
    # A black inward cube around the points marked LightVolumeAPI: must be skipped (else L0 = 0).
    vol = inward_cube(st, "/World/Volume", 0.9, material(st, "/World/Black", (0.0, 0.0, 0.0)))
    vol.GetPrim().AddAppliedSchema("LightVolumeAPI")
    st.Save()
    pts = np.array([[0.0, 0.0, 0.0], [0.3, -0.5, 0.6]])
    for method in ("split", "brute"):
        r = run(p, pts, method, 1)
        for i in range(len(pts)):
            report(f"(a) furnace {method} p={pts[i].tolist()}", r, i, [2, 2, 2], np.zeros((3, 3)), tol=0.01)


def check_sphere(tmp: Path):
    """(b) SphereLight radius r at distance d: L0 = L(1-cos t)/2, L1 = L
    sin^2 t/2 towards it."""
    for normalize in (False, True):
        p = tmp / f"sphere_{normalize}.usda"
        st = new_stage(p)
        lt = light_common(
            UsdLux.SphereLight.Define(st, "/World/Sphere"),
            3.0,
            (1.0, 0.5, 0.25),
            exposure=1.0 if normalize else 0.0,
            normalize=normalize,
        )
        r_, c = 0.5, np.array([0.6, -0.8, 1.5])
        lt.CreateRadiusAttr(r_)
        UsdGeom.XformCommonAPI(lt).SetTranslate(Gf.Vec3d(*c))
        st.Save()
        L = 3.0 * (2.0 if normalize else 1.0) * np.array([1.0, 0.5, 0.25])
        if normalize:
            L = L / (4 * math.pi * r_ * r_)
        d = np.linalg.norm(c)
        t = math.asin(r_ / d)
        want0 = L * (1 - math.cos(t)) / 2
        want1 = (L * math.sin(t) ** 2 / 2)[:, None] * (c / d)[None, :]
        for method in ("split", "brute"):
            res = run(p, np.zeros((1, 3)), method, 2)
            report(f"(b) sphere light {method} normalize={normalize}", res, 0, want0, want1, tol=0.01)


def check_rect_disk(tmp: Path):
    """RectLight / DiskLight rotated like the Cornell light (rotateX -90, so
    emitting along world -Y): front point vs quadrature, back point = 0."""
    for kind in ("rect", "disk"):
        p = tmp / f"{kind}.usda"
        st = new_stage(p)
        if kind == "rect":
            lt = UsdLux.RectLight.Define(st, "/World/L")
            lt.CreateWidthAttr(1.3)
            lt.CreateHeightAttr(1.05)
        else:
            lt = UsdLux.DiskLight.Define(st, "/World/L")
            lt.CreateRadiusAttr(0.6)
        light_common(lt, 17.0, (1.0, 0.7, 0.25), normalize=(kind == "disk"))
        xf = UsdGeom.XformCommonAPI(lt)
        xf.SetTranslate(Gf.Vec3d(0.2, 1.0, -0.1))
        xf.SetRotate(Gf.Vec3f(-90, 0, 0))
        st.Save()
        L = 17.0 * np.array([1.0, 0.7, 0.25])
        centre = np.array([0.2, 1.0, -0.1])
        if kind == "rect":
            ax, ay = np.array([0.65, 0, 0]), np.array([0, 0, -0.525])  # local X, Y after rotateX(-90)
        else:
            ax, ay = np.array([0.6, 0, 0]), np.array([0, 0, -0.6])
            L = L / (math.pi * 0.36)
        normal = np.array([0.0, -1.0, 0.0])
        pts = np.array([[0.0, 0.0, 0.0], [0.9, 0.85, 0.4], [0.0, 2.0, 0.0]])
        for method in ("split", "brute"):
            res = run(p, pts, method, 3)
            for i, pt in enumerate(pts):
                o, v = quad_planar(pt, centre, ax, ay, normal, kind)
                report(
                    f"{kind} light {method} p={pt.tolist()}",
                    res,
                    i,
                    L * o,
                    L[:, None] * v[None, :],
                    tol=0.01 if o > 0 else 1e-9,
                    note="(back side: want 0)" if o == 0 else "",
                )


def check_dome_ground(tmp: Path):
    """DomeLight constant L over a single-sided ground of albedo rho (a 2000 m
    quad, 1 m below): L0 = L(1+rho)/2, L1_y = L(1-rho)/2; and no ground:
    L0 = L, L1 = 0."""
    L, rho = np.array([0.55, 0.7, 1.0]), 0.4
    for with_ground in (False, True):
        p = tmp / f"dome_{with_ground}.usda"
        st = new_stage(p)
        light_common(UsdLux.DomeLight.Define(st, "/World/Sky"), 1.0, tuple(L))
        if with_ground:
            ground(st, "/World/Ground", 1000.0, material(st, "/World/M", (rho,) * 3))
        st.Save()
        want0 = L * (1 + rho) / 2 if with_ground else L
        want1 = np.zeros((3, 3))
        if with_ground:
            want1[:, 1] = L * (1 - rho) / 2
        for method in ("split", "brute"):
            res = run(p, np.array([[0.0, 1.0, 0.0]]), method, 4)
            report(
                f"dome ground={with_ground} {method}",
                res,
                0,
                want0,
                want1,
                tol=0.01,
                note="(finite 2000 m ground: ~1e-3 low)" if with_ground else "",
            )


def check_distant_ground(tmp: Path):
    """DistantLight (normalize, 0.53 deg) over a ground of albedo rho:
    L0 = E/(4pi) + Lg/2, L1 = E s/(2pi) - (0, Lg/2, 0), Lg = rho E cos/pi."""
    E, rho = 3.0 * np.array([1.0, 0.92, 0.8]), 0.4
    p = tmp / "distant.usda"
    st = new_stage(p)
    lt = light_common(UsdLux.DistantLight.Define(st, "/World/Sun"), 3.0, (1.0, 0.92, 0.8), normalize=True)
    lt.CreateAngleAttr(0.53)
    UsdGeom.XformCommonAPI(lt).SetRotate(Gf.Vec3f(-50, 30, 0))
    ground(st, "/World/Ground", 1000.0, material(st, "/World/M", (rho,) * 3))
    st.Save()
    M = np.array(UsdGeom.Xformable(st.GetPrimAtPath("/World/Sun")).ComputeLocalToWorldTransform(0)).reshape(4, 4)
    s = -(np.array([0, 0, -1.0]) @ M[:3, :3])
    s /= np.linalg.norm(s)
    Lg = rho * E * s[1] / math.pi
    want0 = E / (4 * math.pi) + Lg / 2
    want1 = E[:, None] * s[None, :] / (2 * math.pi)
    want1[:, 1] -= Lg / 2
    for method in ("split", "brute"):
        res = run(p, np.array([[0.0, 1.0, 0.0]]), method, 5)
        report(
            f"distant+ground {method} (sun elev {math.degrees(math.asin(s[1])):.1f} deg)",
            res,
            0,
            want0,
            want1,
            tol=0.01,
        )


def check_sidedness(tmp: Path):
    """Emissive unit quad (Le=1, no diffuse) 1 m in front of / behind a point;
    single-sided, leftHanded and doubleSided variants."""
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])  # +Z side, -Z side
    o, v = quad_planar(pts[0], np.zeros(3), np.array([0.5, 0, 0]), np.array([0, 0.5, 0]), np.array([0, 0, 1.0]), "rect")
    for variant in ("rightHanded", "leftHanded", "doubleSided"):
        p = tmp / f"side_{variant}.usda"
        st = new_stage(p)
        mesh(
            st,
            "/World/Q",
            [(-0.5, -0.5, 0), (0.5, -0.5, 0), (0.5, 0.5, 0), (-0.5, 0.5, 0)],
            [[0, 1, 2, 3]],
            material(st, "/World/M", (0, 0, 0), (1, 1, 1)),
            double_sided=(variant == "doubleSided"),
            left_handed=(variant == "leftHanded"),
        )
        st.Save()
        res = R.reference_sh(str(p), pts, SPP["brute"], seed=6)  # emissive geometry: uniform directions
        front = 1 if variant == "leftHanded" else 0  # right-handed CCW: +Z normal faces the +Z point
        for i in range(2):
            want0, want1 = np.zeros(3), np.zeros((3, 3))
            if i == front:
                want0 = np.full(3, o)
                want1 = np.tile(v if i == 0 else v * np.array([1, 1, -1]), (3, 1))
            note = "(back side: want 0)" if i != front else ""
            if variant == "doubleSided" and i != front:
                note = "(emission is one-sided even when doubleSided)"
            report(
                f"emissive quad {variant} p={pts[i].tolist()}",
                res,
                i,
                want0,
                want1,
                tol=0.01 if i == front else 1e-9,
                note=note,
            )


def check_cornell(spp: int, brute_spp: int):
    """Cornell: split vs brute at sample voxels (independent runs, z-scores);
    null vs opaque-black light shape with the brute method, as a paired run
    (same seed, so paths only differ where they meet the light shape)."""
    st = Usd.Stage.Open(str(CORNELL))
    P, Rz, _ = R.volume_centres(st, "/Cornell/LightVolume")
    print(f"cornell volume resolution {Rz.tolist()} = {len(P)} voxels", flush=True)
    rng = np.random.default_rng(0)
    idx = np.sort(rng.choice(len(P), 24, replace=False))
    names = ["centre", "just below light", "upper corner"]
    pts = np.vstack([P[idx], [[277.5, 277.5, 277.5], [277.5, 538.68, 277.5], [100.0, 500.0, 100.0]]])
    a = R.reference_sh(str(CORNELL), pts, spp, seed=7, method="split")
    b = R.reference_sh(str(CORNELL), pts, brute_spp, seed=8, method="brute")
    c = R.reference_sh(str(CORNELL), pts, brute_spp, seed=8, method="brute", light_bsdf="black")
    live = a.L0.max(axis=1) > 0
    z = (a.L0 - b.L0)[live] / np.sqrt(a.L0_stderr**2 + b.L0_stderr**2)[live]
    rel = (c.L0 - b.L0)[live] / b.L0[live]
    out = dict(
        points=pts.tolist(),
        split_L0=a.L0.tolist(),
        split_L0_stderr=a.L0_stderr.tolist(),
        brute_L0=b.L0.tolist(),
        brute_L0_stderr=b.L0_stderr.tolist(),
        black_L0=c.L0.tolist(),
        split_vs_brute_z_rms=float(np.sqrt((z**2).mean())),
        split_vs_brute_z_max=float(np.abs(z).max()),
        split_vs_brute_z_mean=float(z.mean()),
        black_minus_null_rel_mean=rel.mean(axis=0).tolist(),
        black_minus_null_rel_min=rel.min(axis=0).tolist(),
        black_minus_null_rel_max=rel.max(axis=0).tolist(),
        black_minus_null_rel_of_sums=((c.L0[live].sum(0) - b.L0[live].sum(0)) / b.L0[live].sum(0)).tolist(),
        seconds=dict(split=a.seconds, brute=b.seconds, black=c.seconds),
        spp=spp,
        brute_spp=brute_spp,
    )
    print(
        f"cornell split ({spp} spp) vs brute ({brute_spp} spp), {live.sum()} live points x 3 channels: "
        f"z mean {z.mean():+.2f}, rms {out['split_vs_brute_z_rms']:.2f}, max |z| {out['split_vs_brute_z_max']:.2f}",
        flush=True,
    )
    print(
        f"cornell opaque-black light shape minus null (paired brute runs): mean rel L0 "
        f"{np.round(rel.mean(0), 5)}, range [{np.round(rel.min(0), 5)}, {np.round(rel.max(0), 5)}], "
        f"of the summed L0 {np.round(out['black_minus_null_rel_of_sums'], 5)}",
        flush=True,
    )
    for k, name in enumerate(names):
        i = len(pts) - len(names) + k
        print(
            f"   {name} {pts[i].tolist()}: null {np.round(b.L0[i], 5)} +- {np.round(b.L0_stderr[i], 5)}; "
            f"black {np.round(c.L0[i], 5)}; split {np.round(a.L0[i], 5)} +- {np.round(a.L0_stderr[i], 5)}",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--spp", type=int, default=1 << 16, help="split-method spp of the analytic checks")
    ap.add_argument("--brute-spp", type=int, default=1 << 22, help="brute-method spp of the analytic checks")
    ap.add_argument("--cornell", action="store_true")
    ap.add_argument("--cornell-spp", type=int, default=1 << 16)
    ap.add_argument("--cornell-brute-spp", type=int, default=1 << 20)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    SPP.update(split=args.spp, brute=args.brute_spp)
    extra = {}
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        check_furnace(tmp)
        check_sphere(tmp)
        check_rect_disk(tmp)
        check_dome_ground(tmp)
        check_distant_ground(tmp)
        check_sidedness(tmp)
    if args.cornell:
        extra["cornell"] = check_cornell(args.cornell_spp, args.cornell_brute_spp)
    fails = [r["name"] for r in RESULTS if r["ok"] is False]
    print(f"{sum(r['ok'] is True for r in RESULTS)} passed, {len(fails)} failed")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(dict(checks=RESULTS, **extra), indent=1))
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
