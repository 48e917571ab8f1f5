"""Writes samples/overlap/overlap.usda (run from anywhere; overwrites it), and moves its crate.

    .venv/bin/python samples/overlap/make_overlap.py               # writes overlap.usda
    .venv/bin/python samples/overlap/make_overlap.py --move LAYER  # after the bake: rotates and moves
                                                                   # /Overlap/Crate in LAYER

A 4 m x 3 m x 4 m room (metres, Y up; floor, back and side walls) lit by a baked ceiling
RectLight, with four overlapping light volumes and two runtime lights (PointLightVolumeAPI: a
spot and a small panel):

  /Overlap/Room     regular, weight 0, the whole room (12 x 9 x 12 voxels)
  /Overlap/Detail   regular, weight 1, 2 m cube in a corner (6^3), blended over Room (0.25 m)
  /Overlap/Glow     additive, warm tint (colour (1, 0.6, 0.3), intensity 0.25), over the floor
  /Overlap/Crate    regular, weight 2, a crate with its own lamp inside its 1.2 m volume (6^3);
                    `--move` turns the crate (its mesh, its lamp and its volume together) 35 deg
                    about Y and shifts it 0.4 m after the bake, so its lighting moves with it.

Every input is authored explicitly so consumers without the schema plugin see the same values,
except lightVolume:dering: unauthored, `bake --dering` / `pack --dering` decide (fallback none).
"""

from __future__ import annotations

import sys
from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
import make_samples  # noqa: E402  (the shared helpers of samples/make_samples.py)

CRATE_MOVE = {"translate": (0.4, 0.0, -0.3), "rotate_y": 35.0}


def _volume(
    stage, path, translate, scale, *, weight=0.0, additive=False, colour=(1, 1, 1), intensity=1.0, vpm=3.0, blend=0.25
):
    vol = UsdGeom.Xform.Define(stage, path)
    api = UsdGeom.XformCommonAPI(vol)
    api.SetTranslate(Gf.Vec3d(*translate))
    api.SetScale(Gf.Vec3f(*scale))
    prim = vol.GetPrim()
    make_samples._apply_volume(prim)
    prim.GetAttribute("lightVolume:voxelsPerMeter").Set(vpm)
    T = Sdf.ValueTypeNames
    for name, t, v in (
        ("weight", T.Float, weight),
        ("additive", T.Bool, additive),
        ("color", T.Color3f, Gf.Vec3f(*colour)),
        ("intensity", T.Float, intensity),
        ("smoothBlending", T.Float, blend),
        ("exposure", T.Float, 0.0),
        ("shadows", T.Float, 0.0),
        ("highlights", T.Float, 0.0),
    ):
        prim.CreateAttribute(f"lightVolume:{name}", t).Set(v)
    return vol


def make(path: Path) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Overlap")
    stage.SetDefaultPrim(root.GetPrim())
    white = make_samples._material(stage, "/Overlap/Materials/White", (0.7, 0.7, 0.7))
    red = make_samples._material(stage, "/Overlap/Materials/Red", (0.6, 0.1, 0.08))
    wood = make_samples._material(stage, "/Overlap/Materials/Wood", (0.6, 0.45, 0.3))
    h, top = 2.0, 3.0
    g = "/Overlap/Geometry/"
    make_samples._quad(stage, g + "Floor", (-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h), white)
    make_samples._quad(stage, g + "Back", (-h, 0, -h), (h, 0, -h), (h, top, -h), (-h, top, -h), white)
    make_samples._quad(stage, g + "Left", (-h, 0, -h), (-h, top, -h), (-h, top, h), (-h, 0, h), red)

    ceiling = UsdLux.RectLight.Define(stage, "/Overlap/Lights/Ceiling")  # baked
    api = UsdGeom.XformCommonAPI(ceiling)
    api.SetTranslate(Gf.Vec3d(0.0, 2.9, 0.0))
    api.SetRotate(Gf.Vec3f(-90.0, 0.0, 0.0))
    ceiling.CreateWidthAttr(1.0)
    ceiling.CreateHeightAttr(1.0)
    ceiling.CreateIntensityAttr(8.0)
    ceiling.CreateColorAttr(Gf.Vec3f(1.0, 0.95, 0.9))

    spot = UsdLux.SphereLight.Define(stage, "/Overlap/Lights/Spot")  # runtime
    api = UsdGeom.XformCommonAPI(spot)
    api.SetTranslate(Gf.Vec3d(1.2, 2.5, 1.0))
    api.SetRotate(Gf.Vec3f(-90.0, 0.0, 0.0))
    spot.CreateRadiusAttr(0.05)
    spot.CreateIntensityAttr(800.0)
    spot.CreateColorAttr(Gf.Vec3f(0.8, 0.9, 1.0))
    shaping = UsdLux.ShapingAPI.Apply(spot.GetPrim())
    shaping.CreateShapingConeAngleAttr(40.0)
    shaping.CreateShapingConeSoftnessAttr(0.3)
    panel = UsdLux.RectLight.Define(stage, "/Overlap/Lights/Panel")  # runtime
    api = UsdGeom.XformCommonAPI(panel)
    api.SetTranslate(Gf.Vec3d(-1.9, 1.2, 0.5))
    api.SetRotate(Gf.Vec3f(0.0, -90.0, 0.0))
    panel.CreateWidthAttr(0.6)
    panel.CreateHeightAttr(0.4)
    panel.CreateIntensityAttr(6.0)
    for light in (spot, panel):
        prim = light.GetPrim()
        prim.AddAppliedSchema("PointLightVolumeAPI")
        prim.CreateAttribute("pointLightVolume:brightnessCutoff", Sdf.ValueTypeNames.Float).Set(0.05)

    _volume(stage, "/Overlap/Room", (0.0, 1.5, 0.0), (4.0, 3.0, 4.0), weight=0.0)
    _volume(stage, "/Overlap/Detail", (-1.0, 1.0, -1.0), (2.0, 2.0, 2.0), weight=1.0)
    _volume(
        stage, "/Overlap/Glow", (0.3, 0.5, 0.3), (2.0, 1.0, 2.0), additive=True, colour=(1.0, 0.6, 0.3), intensity=0.25
    )

    crate = UsdGeom.Xform.Define(stage, "/Overlap/Crate")  # moves as one after the bake
    UsdGeom.XformCommonAPI(crate).SetTranslate(Gf.Vec3d(1.0, 0.0, 1.0))
    UsdGeom.XformCommonAPI(crate).SetRotate(Gf.Vec3f(0.0, 0.0, 0.0))
    s = 0.25
    corners = [(x, y + s, z) for z in (-s, s) for y in (-s, s) for x in (-s, s)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    make_samples._mesh(stage, "/Overlap/Crate/Box", corners, faces, wood)
    lamp = UsdLux.SphereLight.Define(stage, "/Overlap/Crate/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate(Gf.Vec3d(0.35, 0.8, 0.0))
    lamp.CreateRadiusAttr(0.05)
    lamp.CreateIntensityAttr(300.0)
    lamp.CreateColorAttr(Gf.Vec3f(1.0, 0.7, 0.4))
    _volume(stage, "/Overlap/Crate/Volume", (0.0, 0.6, 0.0), (1.2, 1.2, 1.2), weight=2.0, vpm=5.0)
    stage.GetRootLayer().Save()


def move_crate(layer_path: str) -> None:
    """Turn and shift /Overlap/Crate (mesh, lamp and volume) in the given layer, after a bake."""
    stage = Usd.Stage.Open(layer_path)
    api = UsdGeom.XformCommonAPI(stage.GetPrimAtPath("/Overlap/Crate"))
    api.SetTranslate(
        Gf.Vec3d(1.0 + CRATE_MOVE["translate"][0], CRATE_MOVE["translate"][1], 1.0 + CRATE_MOVE["translate"][2])
    )
    api.SetRotate(Gf.Vec3f(0.0, CRATE_MOVE["rotate_y"], 0.0))
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--move":
        move_crate(sys.argv[2])
        print("moved /Overlap/Crate in", sys.argv[2])
    else:
        out = HERE / "overlap.usda"
        out.unlink(missing_ok=True)
        make(out)
        print("wrote", out)
