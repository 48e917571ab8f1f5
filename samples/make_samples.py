"""Writes the bundled sample stages (run from anywhere; overwrites them).

    python samples/make_samples.py

cornell/cornell.usda   the Cornell box (cm, Y up) with one RectLight and a light volume
courtyard/courtyard.usda  a sky-lit courtyard (m, Y up): DomeLight sky, DistantLight sun
"""

from __future__ import annotations

from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

HERE = Path(__file__).resolve().parent


def _material(stage: Usd.Stage, path: str, diffuse, emissive=None) -> UsdShade.Material:
    mat = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, path + "/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive is not None:
        shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return mat


def _mesh(stage, path, points, faces, material=None) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in points])
    mesh.CreateFaceVertexCountsAttr([len(f) for f in faces])
    mesh.CreateFaceVertexIndicesAttr([i for f in faces for i in f])
    mesh.CreateSubdivisionSchemeAttr("none")
    if material is not None:
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _quad(stage, path, a, b, c, d, material):
    """One quad; counter-clockwise a-b-c-d seen from the side its normal faces."""
    return _mesh(stage, path, [a, b, c, d], [[0, 1, 2, 3]], material)


def _box(stage, path, centre, size, rot_y_deg, material):
    """A closed box with outward normals, rotated about +Y."""
    sx, sy, sz = (s / 2 for s in size)
    corners = [(x, y, z) for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    mesh = _mesh(stage, path, corners, faces, material)
    xf = UsdGeom.XformCommonAPI(mesh)
    xf.SetTranslate(Gf.Vec3d(*centre))
    xf.SetRotate(Gf.Vec3f(0, rot_y_deg, 0))
    return mesh


def _apply_volume(prim: Usd.Prim) -> None:
    prim.AddAppliedSchema("LightVolumeAPI")
    # Authored explicitly so that consumers without the schema plugin see them.
    prim.CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(True)
    prim.CreateAttribute("lightVolume:voxelsPerMeter", Sdf.ValueTypeNames.Float).Set(3.0)


def make_cornell(path: Path) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    root = UsdGeom.Xform.Define(stage, "/Cornell")
    stage.SetDefaultPrim(root.GetPrim())
    white = _material(stage, "/Cornell/Materials/White", (0.73, 0.73, 0.73))
    red = _material(stage, "/Cornell/Materials/Red", (0.63, 0.065, 0.05))
    green = _material(stage, "/Cornell/Materials/Green", (0.14, 0.45, 0.091))
    s = 555.0
    g = "/Cornell/Geometry/"
    _quad(stage, g + "Floor", (0, 0, 0), (0, 0, s), (s, 0, s), (s, 0, 0), white)
    _quad(stage, g + "Ceiling", (0, s, 0), (s, s, 0), (s, s, s), (0, s, s), white)
    _quad(stage, g + "Back", (0, 0, 0), (s, 0, 0), (s, s, 0), (0, s, 0), white)
    _quad(stage, g + "Left", (s, 0, 0), (s, 0, s), (s, s, s), (s, s, 0), red)
    _quad(stage, g + "Right", (0, 0, 0), (0, s, 0), (0, s, s), (0, 0, s), green)
    _box(stage, g + "ShortBlock", (185.0, 82.5, 169.0), (165, 165, 165), -18.0, white)
    _box(stage, g + "TallBlock", (368.0, 165.0, 351.0), (165, 330, 165), 17.0, white)
    light = UsdLux.RectLight.Define(stage, "/Cornell/Lights/CeilingLight")
    light.CreateWidthAttr(130.0)
    light.CreateHeightAttr(105.0)
    light.CreateIntensityAttr(17.0)
    light.CreateColorAttr(Gf.Vec3f(1.0, 12.0 / 17.0, 4.0 / 17.0))
    lx = UsdGeom.XformCommonAPI(light)
    lx.SetTranslate(Gf.Vec3d(s / 2, s - 0.5, s / 2))
    lx.SetRotate(Gf.Vec3f(-90.0, 0.0, 0.0))  # local -Z (emission) -> world -Y
    vol = UsdGeom.Xform.Define(stage, "/Cornell/LightVolume")
    vx = UsdGeom.XformCommonAPI(vol)
    vx.SetTranslate(Gf.Vec3d(s / 2, s / 2, s / 2))
    vx.SetScale(Gf.Vec3f(s, s, s))
    _apply_volume(vol.GetPrim())
    stage.GetRootLayer().Save()


def make_courtyard(path: Path) -> None:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Courtyard")
    stage.SetDefaultPrim(root.GetPrim())
    ground = _material(stage, "/Courtyard/Materials/Ground", (0.35, 0.33, 0.3))
    stone = _material(stage, "/Courtyard/Materials/Stone", (0.6, 0.55, 0.5))
    g = "/Courtyard/Geometry/"
    h = 20.0
    _quad(stage, g + "Ground", (-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h), ground)
    # Four buildings around a 10 m x 10 m courtyard, with gaps at the corners.
    _box(stage, g + "North", (0.0, 3.0, -7.0), (10.0, 6.0, 4.0), 0.0, stone)
    _box(stage, g + "South", (0.0, 2.0, 7.0), (10.0, 4.0, 4.0), 0.0, stone)
    _box(stage, g + "East", (7.0, 4.0, 0.0), (4.0, 8.0, 8.0), 0.0, stone)
    _box(stage, g + "West", (-7.0, 2.5, 0.0), (4.0, 5.0, 8.0), 0.0, stone)
    sky = UsdLux.DomeLight.Define(stage, "/Courtyard/Lights/Sky")
    sky.CreateIntensityAttr(1.0)
    sky.CreateColorAttr(Gf.Vec3f(0.55, 0.7, 1.0))
    sun = UsdLux.DistantLight.Define(stage, "/Courtyard/Lights/Sun")
    sun.CreateIntensityAttr(3.0)  # with normalize: illuminance facing the sun, lux
    sun.CreateNormalizeAttr(True)
    sun.CreateAngleAttr(0.53)
    sun.CreateColorAttr(Gf.Vec3f(1.0, 0.92, 0.8))
    UsdGeom.XformCommonAPI(sun).SetRotate(Gf.Vec3f(-50.0, 30.0, 0.0))
    vol = UsdGeom.Xform.Define(stage, "/Courtyard/LightVolume")
    vx = UsdGeom.XformCommonAPI(vol)
    vx.SetTranslate(Gf.Vec3d(0.0, 2.0, 0.0))
    vx.SetScale(Gf.Vec3f(10.0, 4.0, 10.0))
    _apply_volume(vol.GetPrim())
    stage.GetRootLayer().Save()


if __name__ == "__main__":
    for sub, make in (("cornell", make_cornell), ("courtyard", make_courtyard)):
        (HERE / sub).mkdir(exist_ok=True)
        out = HERE / sub / f"{sub}.usda"
        out.unlink(missing_ok=True)
        make(out)
        print("wrote", out)
