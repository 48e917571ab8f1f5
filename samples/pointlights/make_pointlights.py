"""Writes samples/pointlights/pointlights.usda (run from anywhere; overwrites it).

    .venv/bin/python samples/pointlights/make_pointlights.py

A 10 m x 10 m floor with a box under a bluish DomeLight (baked into the light volume) and four
runtime lights with PointLightVolumeAPI, left out of the bake and evaluated analytically at run
time (usdlightvol.pointlights): a SphereLight bulb, a SphereLight spot (ShapingAPI), a RectLight
panel and a DiskLight.  Metres, Y up.  Every input is authored explicitly so that consumers
without the schema plugin see the same values.  Afterwards it prints the packed runtime lights
and E/pi on the floor under each of them.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import make_samples  # noqa: E402  (the shared helpers of samples/make_samples.py)


def _mesh(stage, path, points, faces, material, translate=(0, 0, 0)):
    mesh = make_samples._mesh(stage, path, points, faces, material)
    UsdGeom.XformCommonAPI(mesh).SetTranslate(Gf.Vec3d(*translate))
    return mesh


def _runtime(light, *, cutoff=0.05, light_range=None):
    """PointLightVolumeAPI with its inputs authored (range only where it is set by hand)."""
    prim = light.GetPrim()
    prim.AddAppliedSchema("PointLightVolumeAPI")
    prim.CreateAttribute("pointLightVolume:brightnessCutoff", Sdf.ValueTypeNames.Float).Set(cutoff)
    if light_range is not None:
        prim.CreateAttribute("pointLightVolume:range", Sdf.ValueTypeNames.Float).Set(light_range)
    return light


def _place(light, translate, rotate=(0.0, 0.0, 0.0)):
    api = UsdGeom.XformCommonAPI(light)
    api.SetTranslate(Gf.Vec3d(*translate))
    api.SetRotate(Gf.Vec3f(*rotate))
    return light


def make(path: Path) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/PointLights")
    stage.SetDefaultPrim(root.GetPrim())
    floor = make_samples._material(stage, "/PointLights/Materials/Floor", (0.5, 0.5, 0.5))
    box = make_samples._material(stage, "/PointLights/Materials/Box", (0.7, 0.6, 0.45))
    h = 5.0
    _mesh(stage, "/PointLights/Geometry/Floor", [(-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h)], [[0, 1, 2, 3]], floor)
    s = 0.5
    corners = [(x, y, z) for z in (-s, s) for y in (-s, s) for x in (-s, s)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    _mesh(stage, "/PointLights/Geometry/Box", corners, faces, box, translate=(0.0, 0.5, 0.0))

    sky = UsdLux.DomeLight.Define(stage, "/PointLights/Lights/Sky")  # baked
    sky.CreateIntensityAttr(0.3)
    sky.CreateColorAttr(Gf.Vec3f(0.6, 0.75, 1.0))

    bulb = _place(UsdLux.SphereLight.Define(stage, "/PointLights/Lights/Bulb"), (-2.5, 1.5, -2.0))
    bulb.CreateRadiusAttr(0.1)
    bulb.CreateIntensityAttr(200.0)
    bulb.CreateColorAttr(Gf.Vec3f(1.0, 0.8, 0.6))
    _runtime(bulb)

    spot = _place(UsdLux.SphereLight.Define(stage, "/PointLights/Lights/Spot"), (2.5, 3.0, -2.0), (-90.0, 0.0, 0.0))
    spot.CreateRadiusAttr(0.05)
    spot.CreateIntensityAttr(2000.0)
    spot.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 0.9))
    shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
    shaping.CreateShapingConeAngleAttr(35.0)
    shaping.CreateShapingConeSoftnessAttr(0.4)
    _runtime(spot)

    panel = _place(UsdLux.RectLight.Define(stage, "/PointLights/Lights/Panel"), (0.0, 2.5, 2.0), (-90.0, 0.0, 0.0))
    panel.CreateWidthAttr(1.0)
    panel.CreateHeightAttr(0.5)
    panel.CreateIntensityAttr(20.0)
    panel.CreateColorAttr(Gf.Vec3f(0.8, 0.9, 1.0))
    _runtime(panel, light_range=8.0)

    disk = _place(UsdLux.DiskLight.Define(stage, "/PointLights/Lights/Disk"), (-2.5, 2.0, 2.5), (-90.0, 0.0, 0.0))
    disk.CreateRadiusAttr(0.25)
    disk.CreateIntensityAttr(40.0)
    disk.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.3))
    _runtime(disk)

    vol = UsdGeom.Xform.Define(stage, "/PointLights/LightVolume")
    vx = UsdGeom.XformCommonAPI(vol)
    vx.SetTranslate(Gf.Vec3d(0.0, 2.0, 0.0))
    vx.SetScale(Gf.Vec3f(10.0, 4.0, 10.0))
    make_samples._apply_volume(vol.GetPrim())
    stage.GetRootLayer().Save()


def summary(path: Path) -> None:
    from usdlightvol.pointlights import irradiance, pack_stage

    lights = pack_stage(Usd.Stage.Open(str(path)))
    up = np.array([0.0, 1.0, 0.0])
    for lt in lights:
        below = np.array([lt.position[0], 0.0, lt.position[2]])
        e = irradiance(lights, below[None], up[None])[0]
        print(
            f"  {lt.path:28s} {lt.kind:5s} range {lt.range:5.2f} m   E/pi on the floor below: "
            f"({e[0]:.3f}, {e[1]:.3f}, {e[2]:.3f})"
        )


if __name__ == "__main__":
    out = HERE / "pointlights.usda"
    out.unlink(missing_ok=True)
    make(out)
    print("wrote", out)
    summary(out)
