"""Writes samples/tworooms/tworooms.usda (run from anywhere; overwrites it).

    .venv/bin/python samples/tworooms/make_tworooms.py

Two 4 m x 3 m x 4 m rooms side by side (room A: x in [-4, 0], room B: x in [0, 4]; metres, Y
up) joined by a doorway (1 m wide, 2.2 m high, z in [0.6, 1.6]) in the 0.2 m partition wall at
x = 0.  One lamp in room A, a SphereLight with PointLightVolumeAPI and
`pointLightVolume:bakedShadows`: it is evaluated analytically at run time, and the bake stores
its shadow mask in the light volume over both rooms, so room B is lit only through the doorway.
Room B also has a dim baked ceiling panel (fill=False leaves it out).  Every input is authored
explicitly so that consumers without the schema plugin see the same values.  Afterwards it
prints the lamp's packed range.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import make_samples  # noqa: E402  (the shared helpers of samples/make_samples.py)

ROOM_X, HEIGHT, HALF_Z = 4.0, 3.0, 2.0  # each room's width (x), height, half depth (z)
WALL = 0.1  # half thickness of the partition wall
DOOR_Z = (0.6, 1.6)  # doorway span in z
DOOR_TOP = 2.2  # doorway height
LAMP = (-2.5, 2.2, -1.0)  # lamp centre (room A)
LAMP_RADIUS = 0.1
LAMP_INTENSITY = 320.0  # radiance (nits) before colour
LAMP_COLOR = (1.0, 0.9, 0.75)
LAMP_CUTOFF = 0.05  # range = r sqrt(max(colour) L / cutoff) = 8 m


def _slab(stage, path, x0, x1, y0, y1, z0, z1, material):
    """An axis-aligned closed box from its bounds."""
    return make_samples._box(
        stage, path, ((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2), (x1 - x0, y1 - y0, z1 - z0), 0.0, material
    )


def make(path: Path, fill: bool = True) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/TwoRooms")
    stage.SetDefaultPrim(root.GetPrim())
    plaster = make_samples._material(stage, "/TwoRooms/Materials/Plaster", (0.7, 0.68, 0.65))
    floor = make_samples._material(stage, "/TwoRooms/Materials/Floor", (0.4, 0.32, 0.25))
    g = "/TwoRooms/Geometry/"
    X, H, Z, t = ROOM_X, HEIGHT, HALF_Z, 0.2  # outer shell: 0.2 m thick slabs around both rooms
    _slab(stage, g + "Floor", -X - t, X + t, -t, 0.0, -Z - t, Z + t, floor)
    _slab(stage, g + "Ceiling", -X - t, X + t, H, H + t, -Z - t, Z + t, plaster)
    _slab(stage, g + "WallWest", -X - t, -X, 0.0, H, -Z, Z, plaster)
    _slab(stage, g + "WallEast", X, X + t, 0.0, H, -Z, Z, plaster)
    _slab(stage, g + "WallNorth", -X - t, X + t, 0.0, H, -Z - t, -Z, plaster)
    _slab(stage, g + "WallSouth", -X - t, X + t, 0.0, H, Z, Z + t, plaster)
    d0, d1 = DOOR_Z
    _slab(stage, g + "Partition1", -WALL, WALL, 0.0, H, -Z, d0, plaster)
    _slab(stage, g + "Partition2", -WALL, WALL, 0.0, H, d1, Z, plaster)
    _slab(stage, g + "Lintel", -WALL, WALL, DOOR_TOP, H, d0, d1, plaster)

    lamp = UsdLux.SphereLight.Define(stage, "/TwoRooms/Lights/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate(Gf.Vec3d(*LAMP))
    lamp.CreateRadiusAttr(LAMP_RADIUS)
    lamp.CreateIntensityAttr(LAMP_INTENSITY)
    lamp.CreateColorAttr(Gf.Vec3f(*LAMP_COLOR))
    prim = lamp.GetPrim()
    prim.AddAppliedSchema("PointLightVolumeAPI")
    prim.CreateAttribute("pointLightVolume:brightnessCutoff", Sdf.ValueTypeNames.Float).Set(LAMP_CUTOFF)
    prim.CreateAttribute("pointLightVolume:bakedShadows", Sdf.ValueTypeNames.Bool).Set(True)

    if fill:  # a dim baked panel on room B's ceiling
        panel = UsdLux.RectLight.Define(stage, "/TwoRooms/Lights/FillB")
        api = UsdGeom.XformCommonAPI(panel)
        api.SetTranslate(Gf.Vec3d(2.0, H - 0.01, 0.0))
        api.SetRotate(Gf.Vec3f(-90.0, 0.0, 0.0))  # local -Z (emission) -> world -Y
        panel.CreateWidthAttr(1.0)
        panel.CreateHeightAttr(1.0)
        panel.CreateIntensityAttr(2.0)
        panel.CreateColorAttr(Gf.Vec3f(0.8, 0.9, 1.0))

    vol = UsdGeom.Xform.Define(stage, "/TwoRooms/LightVolume")
    vx = UsdGeom.XformCommonAPI(vol)
    vx.SetTranslate(Gf.Vec3d(0.0, H / 2, 0.0))
    vx.SetScale(Gf.Vec3f(2 * X, H, 2 * Z))
    make_samples._apply_volume(vol.GetPrim())
    vol.GetPrim().CreateAttribute("lightVolume:shadowsScale", Sdf.ValueTypeNames.Float).Set(1.0)
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    out = HERE / "tworooms.usda"
    out.unlink(missing_ok=True)
    make(out)
    print("wrote", out)
    from usdlightvol.pointlights import pack_stage

    for lt in pack_stage(Usd.Stage.Open(str(out))):
        print(f"  {lt.path}: {lt.kind}, range {lt.range:.2f} m, bakedShadows {lt.baked_shadows}")
