"""Point Light Volumes: model error against integrated physics, and evaluation speed.

    .venv/bin/python bench/pointlight_table.py [--points 1000000] [--lights 128]

Prints Markdown tables.  Physics is E/pi by midpoint quadrature of L cos_r cos_e / r^2 over the
emitter of the UsdLux light (sphere: its visible cap; rect and disk: their area), for a receiver
whose normal faces the light's centre; the model is L0 + dot(L1, n) of
`usdlightvol.runtime.pointlights` read from the same USD prim.  Distances are from the centre in source
radii: sphere radius, disk radius, half the side of a square rect.  Speed is points x lights
per second of `evaluate_lights` (every point in every light's range: the worst case).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol  # noqa: F401  (registers the schema)
from usdlightvol.lights.light import Shaping
from usdlightvol.runtime.pointlights import PackedLight, evaluate_lights, irradiance, read_light
from usdlightvol.usd.volumes import gf_to_numpy

DISTANCES = (1.5, 2.0, 5.0, 10.0, 100.0)
RADIUS = 0.5
L = 10.0


def _light(kind: str) -> Usd.Prim:
    st = Usd.Stage.CreateInMemory()
    _light.stages.append(st)
    if kind in ("point", "spot"):
        light = UsdLux.SphereLight.Define(st, "/L")
        light.CreateRadiusAttr(RADIUS)
        if kind == "spot":
            sh = UsdLux.ShapingAPI.Apply(light.GetPrim())
            sh.CreateShapingConeAngleAttr(40.0)
            sh.CreateShapingConeSoftnessAttr(0.3)
    elif kind == "rect":
        light = UsdLux.RectLight.Define(st, "/L")
        light.CreateWidthAttr(2 * RADIUS)
        light.CreateHeightAttr(2 * RADIUS)
    else:
        light = UsdLux.DiskLight.Define(st, "/L")
        light.CreateRadiusAttr(RADIUS)
    light.CreateIntensityAttr(L)
    UsdGeom.XformCommonAPI(light).SetRotate(Gf.Vec3f(20.0, 35.0, 0.0))
    prim = light.GetPrim()
    prim.AddAppliedSchema("PointLightVolumeAPI")
    prim.CreateAttribute("pointLightVolume:range", Sdf.ValueTypeNames.Float).Set(1e6)
    return prim


_light.stages = []


def _frame(axis):
    t = np.cross(axis, [1.0, 0, 0] if abs(axis[0]) < 0.9 else [0, 1.0, 0])
    t /= np.linalg.norm(t)
    return t, np.cross(axis, t)


def _physics(prim: Usd.Prim, p: np.ndarray, n: np.ndarray, steps: int = 400) -> float:
    """E/pi at p for normal n by quadrature over the emitter (one channel, white light)."""
    m = gf_to_numpy(UsdGeom.XformCache().GetLocalToWorldTransform(prim))
    c, axis = m[3, :3], -m[2, :3] / np.linalg.norm(m[2, :3])
    shaping = None
    if prim.IsA(UsdLux.SphereLight):
        dist = np.linalg.norm(p - c)
        a = (p - c) / dist
        t1, t2 = _frame(a)
        tmax = np.arccos(RADIUS / dist)
        th = (np.arange(steps) + 0.5) / steps * tmax
        ph = (np.arange(2 * steps) + 0.5) / (2 * steps) * 2 * np.pi
        T, P = [x.ravel() for x in np.meshgrid(th, ph)]
        n_e = np.cos(T)[:, None] * a + np.sin(T)[:, None] * (np.cos(P)[:, None] * t1 + np.sin(P)[:, None] * t2)
        q = c + RADIUS * n_e
        dA = RADIUS**2 * np.sin(T) * (tmax / steps) * (np.pi / steps)
        if prim.HasAPI(UsdLux.ShapingAPI):
            shaping = Shaping(axis=axis, cone_angle=40.0, softness=0.3)
    else:
        if prim.IsA(UsdLux.RectLight):
            x = ((np.arange(steps) + 0.5) / steps - 0.5) * 2 * RADIUS
            X, Y = [v.ravel() for v in np.meshgrid(x, x)]
            dA = np.full(X.shape, (2 * RADIUS / steps) ** 2)
        else:
            rr = (np.arange(steps) + 0.5) / steps * RADIUS
            ph = (np.arange(steps) + 0.5) / steps * 2 * np.pi
            R, P = [v.ravel() for v in np.meshgrid(rr, ph)]
            X, Y, dA = R * np.cos(P), R * np.sin(P), R * (RADIUS / steps) * (2 * np.pi / steps)
        q = (np.stack([X, Y, np.zeros_like(X), np.ones_like(X)], axis=1) @ m)[:, :3]
        n_e = np.broadcast_to(axis, q.shape)
    v = q - p
    r2 = np.einsum("kj,kj->k", v, v)
    w = v / np.sqrt(r2)[:, None]
    g = np.maximum(w @ n, 0) * np.maximum(-np.einsum("kj,kj->k", w, n_e), 0) / r2 * dA
    if shaping is not None:
        g = g * shaping.factor(-w)[:, 0]
    return L * g.sum() / np.pi


def accuracy_table() -> str:
    rows = [("point", 0.0), ("spot", 0.0), ("spot", 15.0), ("rect", 0.0), ("rect", 45.0), ("disk", 0.0), ("disk", 45.0)]
    head = "| light | receiver | " + " | ".join(f"{d:g} r" for d in DISTANCES) + " |"
    out = [head, "|" + "---|" * (len(DISTANCES) + 2)]
    for kind, off in rows:
        prim = _light(kind)
        packed = read_light(prim, UsdGeom.XformCache(), Usd.TimeCode.Default())
        c, axis = packed.position, packed.direction
        t1, _ = _frame(axis)
        direction = np.cos(np.radians(off)) * axis + np.sin(np.radians(off)) * t1
        cells = []
        for d in DISTANCES:
            p = c + d * RADIUS * direction
            n = (c - p) / np.linalg.norm(c - p)
            got = irradiance([packed], p[None], n[None], dtype=np.float64)[0, 0]
            cells.append(f"{100 * (got / _physics(prim, p, n) - 1):+.2f}%")
        where = "on axis" if off == 0 else f"{off:g} deg off axis"
        out.append(f"| {kind} | {where} | " + " | ".join(cells) + " |")
    # The alternatives the model replaces, for a sphere on its axis (analytic: E/pi = L sin^2 t).
    for name, fn in (("sphere, plain L1 SH projection", _plain_sh), ("sphere, seed formula with I = L", _seed)):
        cells = []
        for d in DISTANCES:
            s2 = (1.0 / d) ** 2
            cells.append(f"{100 * (fn(d) / s2 - 1):+.2f}%")
        out.append(f"| {name} | facing | " + " | ".join(cells) + " |")
    return "\n".join(out)


def _plain_sh(d):
    """L0 + |L1| of the exact SH projection of a unit-radiance sphere at d radii."""
    s2 = 1.0 / d**2
    return (1 - np.sqrt(1 - s2)) / 2 + s2 / 2


def _seed(d):
    """The reference seed (no mask) with I = L = 1: att (1 + sqrt(d^2 / (d^2 + s^2)))."""
    att = 1.0 / (d * d + 1.0)
    return att * (1 + np.sqrt(d * d / (d * d + 1.0)))


def speed_table(points: int, nlights: int) -> str:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (points, 3))
    out = ["| lights | threads | seconds | points x lights / s |", "|---|---|---|---|"]
    for mix in ("point", "spot", "rect", "disk", "mixed"):
        lights = []
        for i in range(nlights):
            kind = ("point", "spot", "rect", "disk")[i % 4] if mix == "mixed" else mix
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            u, v = _frame(axis)
            planar = kind in ("rect", "disk")
            lights.append(
                PackedLight(
                    kind,
                    rng.uniform(-10, 10, 3),
                    rng.uniform(0.5, 2, 3),
                    40.0,
                    axis,
                    0.5,
                    0.7,
                    0.3,
                    0.3 * u if planar else np.zeros(3),
                    0.3 * v if planar else np.zeros(3),
                )
            )
        for threads in sorted({1, os.cpu_count() or 1}):
            t = time.perf_counter()
            evaluate_lights(lights, pts, threads=threads)
            dt = time.perf_counter() - t
            out.append(f"| {nlights} {mix} | {threads} | {dt:.2f} | {points * nlights / dt / 1e6:.1f} M |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--lights", type=int, default=128)
    args = ap.parse_args()
    print("### Model error: (L0 + dot(L1, n)) / (E/pi by quadrature) - 1, normal facing the light\n")
    print(accuracy_table())
    print(f"\n### Speed: {args.points:g} points x {args.lights} lights, all in range, float32\n")
    print(speed_table(args.points, args.lights))


if __name__ == "__main__":
    main()
