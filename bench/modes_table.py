"""Error of each evaluation mode (linear, geomerics, zh3) against exact irradiance.

    .venv/bin/python bench/modes_table.py            # prints the README table, writes bench/modes.json

Cases (E/pi exact, the SH exact too, so only the evaluation is measured):
- a sphere light of radiance 1 at angular radius 5, 15, 30, 60 and 85 deg, unoccluded: SH and
  E/pi in closed form / by quadrature over the cone;
- sky over ground: CIE overcast sky L = (1 + 2 cos theta) / 3 over the upper hemisphere, a
  grey ground (albedo 0.3) below it lit by that sky, by quadrature on 400k directions;
- the Cornell sample: the Mitsuba 3 reference SH (bench/reference/cornell_17.npz, 65536 spp) at
  300 voxel centres outside the blocks against path-traced E/pi at the same points for 6 axis
  normals (usdlightvol.views.render.path_traced_irradiance, 8192 paths; its own noise is printed).
Errors: RMS over normals uniform on the sphere (Cornell: the 6 axes at every point) of
(mode - exact), relative to the mean exact E/pi; and the signed error facing the light (sphere).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from usdlightvol import sh
from usdlightvol.runtime import modes

ROOT = Path(__file__).resolve().parents[1]


def fibonacci(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _errors(L0, L1, normals, exact):
    """{mode: RMS relative error} for one SH (L0 (3,), L1 (3, 3)) and exact (M, 3)."""
    m = len(normals)
    out = {}
    for mode in modes.MODES:
        v = modes.evaluate(np.tile(L0, (m, 1)), np.tile(L1, (m, 1, 1)), normals, mode)
        out[mode] = float(np.sqrt(np.mean((v - exact) ** 2)) / np.mean(exact))
    return out


def _from_radiance(dirs: np.ndarray, L: np.ndarray):
    """SH (convention of usdlightvol) of radiance L (K,) on equal-weight directions (K, 3)."""
    w = 4 * np.pi / len(dirs)
    L0 = np.full(3, L.sum() * w / (4 * np.pi))
    l1 = (L[:, None] * dirs).sum(0) * w / (2 * np.pi)
    return L0, np.tile(l1, (3, 1))


def _exact(dirs, L, normals, chunk=256):
    w = 4 * np.pi / len(dirs)
    out = np.empty(len(normals))
    for a in range(0, len(normals), chunk):
        cos = np.maximum(normals[a : a + chunk] @ dirs.T, 0.0)
        out[a : a + chunk] = cos @ L * w / np.pi
    return np.tile(out[:, None], (1, 3))


def sphere_rows(normals):
    rows = []
    for deg in (5, 15, 30, 60, 85):
        t = np.radians(deg)
        l0, l1 = sh.sphere_light(1.0, np.sin(t), 1.0)
        L0, L1 = np.full(3, l0), np.tile([0.0, 0.0, l1], (3, 1))
        # exact E/pi: quadrature over the cone about +z (Gauss-Legendre in cos, uniform in phi)
        x, wx = np.polynomial.legendre.leggauss(256)
        mu = np.cos(t) + (1 - np.cos(t)) * (x + 1) / 2
        wmu = wx * (1 - np.cos(t)) / 2
        phi = (np.arange(512) + 0.5) * 2 * np.pi / 512
        s = np.sqrt(1 - mu * mu)
        d = np.stack([np.outer(s, np.cos(phi)), np.outer(s, np.sin(phi)), np.outer(mu, np.ones_like(phi))], -1)
        wts = np.outer(wmu, np.full(512, 2 * np.pi / 512)).ravel()
        d = d.reshape(-1, 3)
        exact = np.empty(len(normals))
        for a in range(0, len(normals), 64):
            exact[a : a + 64] = np.maximum(normals[a : a + 64] @ d.T, 0) @ wts / np.pi
        exact3 = np.tile(exact[:, None], (1, 3))
        err = _errors(L0, L1, normals, exact3)
        facing = {
            m: float(modes.evaluate(L0[None], L1[None], np.array([[0, 0, 1.0]]), m)[0, 0] / np.sin(t) ** 2 - 1)
            for m in modes.MODES
        }
        rows.append({"case": f"sphere light, {deg} deg radius", "rms": err, "facing": facing})
    return rows


def sky_row(normals):
    dirs = fibonacci(400_000)
    up = dirs[:, 1]
    sky = np.where(up > 0, (1 + 2 * up) / 3, 0.0)
    e_ground = np.sum(sky * np.maximum(up, 0)) * 4 * np.pi / len(dirs)  # irradiance on the ground
    L = np.where(up > 0, sky, 0.3 * e_ground / np.pi)
    L0, L1 = _from_radiance(dirs, L)
    return {
        "case": "overcast sky over 0.3 ground",
        "rms": _errors(L0, L1, normals, _exact(dirs, L, normals)),
        "facing": None,
    }


def _outside_blocks(p):
    ok = np.ones(len(p), bool)
    for c, size, rot in (
        ((185.0, 82.5, 169.0), (165, 165, 165), -18.0),
        ((368.0, 165.0, 351.0), (165, 330, 165), 17.0),
    ):
        a = np.radians(rot)
        q = p - np.array(c)
        x = q[:, 0] * np.cos(a) - q[:, 2] * np.sin(a)
        z = q[:, 0] * np.sin(a) + q[:, 2] * np.cos(a)
        inside = (np.abs(x) < size[0] / 2 + 15) & (np.abs(q[:, 1]) < size[1] / 2 + 15) & (np.abs(z) < size[2] / 2 + 15)
        ok &= ~inside
    return ok & np.all((p > 15) & (p < 540), axis=1)


def cornell_row(count=300, samples=8192):
    from pxr import Usd

    from usdlightvol.scene.scene import read_scene
    from usdlightvol.transport.trace import Tracer
    from usdlightvol.views.render import path_traced_irradiance

    ref = np.load(ROOT / "bench" / "reference" / "cornell_17.npz")
    pts, L0, L1 = ref["points"], ref["L0"], ref["L1"]
    keep = np.nonzero(_outside_blocks(pts))[0]
    pick = np.random.default_rng(0).choice(keep, size=min(count, len(keep)), replace=False)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    P = np.repeat(pts[pick], 6, axis=0)
    N = np.tile(axes, (len(pick), 1))
    scene = read_scene(Usd.Stage.Open(str(ROOT / "samples" / "cornell" / "cornell.usda")))
    tracer = Tracer(scene.vertices, scene.triangles)
    t0 = time.perf_counter()
    exact, var = path_traced_irradiance(scene, tracer, P, N, samples=samples, return_variance=True)
    secs = time.perf_counter() - t0
    mean = exact.mean()
    noise = float(np.sqrt(var.mean()) / mean)
    out = {}
    for mode in modes.MODES:
        v = modes.evaluate(np.repeat(L0[pick], 6, axis=0), np.repeat(L1[pick], 6, axis=0), N, mode)
        out[mode] = float(np.sqrt(max(np.mean((v - exact) ** 2) - var.mean(), 0.0)) / mean)
    return {
        "case": f"Cornell box, {len(pick)} points x 6 normals",
        "rms": out,
        "facing": None,
        "reference_noise": noise,
        "seconds": secs,
    }


def main():
    normals = fibonacci(4000)
    rows = sphere_rows(normals) + [sky_row(normals), cornell_row()]
    (ROOT / "bench" / "modes.json").write_text(json.dumps(rows, indent=1) + "\n")
    print("| case | linear | geomerics | zh3 | facing: linear / geomerics / zh3 |")
    print("|---|---|---|---|---|")
    for r in rows:
        f = " / ".join(f"{100 * r['facing'][m]:+.1f}%" for m in modes.MODES) if r["facing"] else ""
        print(f"| {r['case']} | " + " | ".join(f"{100 * r['rms'][m]:.1f}%" for m in modes.MODES) + f" | {f} |")
    c = rows[-1]
    print(
        f"\nCornell: path-traced E/pi noise {100 * c['reference_noise']:.2f}% of the mean (removed in quadrature), "
        f"{c['seconds']:.0f} s"
    )


if __name__ == "__main__":
    main()
