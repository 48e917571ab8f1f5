"""Extraction of geometry, materials, lights and volumes from composed stages."""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from tests.support.scenes import cube, material, mesh, new_stage, place, quad, volume
from usdlightvol import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.scene.scene import read_scene


def _one_light(stage):
    scene = read_scene(stage)
    assert len(scene.lights) == 1
    return scene.lights[0]


def test_sphere_light_radiometry():
    st = new_stage()
    s = place(UsdLux.SphereLight.Define(st, "/S"), translate=(1, 2, 3))
    s.CreateRadiusAttr(0.25)
    s.CreateIntensityAttr(3.0)
    s.CreateExposureAttr(2.0)
    s.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.0))
    light = _one_light(st)
    assert isinstance(light, SphereLight) and light.radius == pytest.approx(0.25)
    assert np.allclose(light.radiance, [12.0, 6.0, 0.0])
    s.CreateNormalizeAttr(True)
    assert np.allclose(_one_light(st).radiance, np.array([12.0, 6.0, 0.0]) / (4 * np.pi * 0.0625))


def test_color_temperature_multiplies_color():
    st = new_stage()
    s = UsdLux.SphereLight.Define(st, "/S")
    s.CreateEnableColorTemperatureAttr(True)
    s.CreateColorTemperatureAttr(3000.0)
    expect = np.array(UsdLux.BlackbodyTemperatureAsRgb(3000.0))
    assert np.allclose(_one_light(st).radiance, expect)
    assert expect[0] > expect[2]  # warm


def test_treat_as_point_keeps_far_field():
    st = new_stage()
    s = UsdLux.SphereLight.Define(st, "/S")
    s.CreateRadiusAttr(0.5)
    s.CreateTreatAsPointAttr(True)
    s.CreateIntensityAttr(2.0)
    light = _one_light(st)
    assert isinstance(light, PointLight)
    assert np.allclose(light.radiance, 2.0 * np.pi * 0.25)


def test_rect_and_disk_and_cylinder_with_scale_and_normalize():
    st = new_stage()
    r = UsdLux.RectLight.Define(st, "/R")
    r.CreateWidthAttr(2.0)
    r.CreateHeightAttr(0.5)
    r.CreateNormalizeAttr(True)
    r.CreateIntensityAttr(10.0)
    UsdGeom.XformCommonAPI(r).SetScale(Gf.Vec3f(2, 1, 1))
    light = _one_light(st)
    assert isinstance(light, AreaLight) and light.area == pytest.approx(2.0)
    assert np.allclose(light.radiance, 5.0)
    st.RemovePrim("/R")
    d = UsdLux.DiskLight.Define(st, "/D")
    d.CreateRadiusAttr(0.5)
    light = _one_light(st)
    assert light.shape == "disk" and light.area == pytest.approx(np.pi * 0.25)
    st.RemovePrim("/D")
    c = UsdLux.CylinderLight.Define(st, "/C")
    c.CreateLengthAttr(2.0)
    c.CreateRadiusAttr(0.1)
    light = _one_light(st)
    assert light.shape == "cylinder" and light.area == pytest.approx(2 * np.pi * 0.1 * 2.0)


def test_rect_light_emits_along_minus_z_one_sided():
    st = new_stage()
    UsdLux.RectLight.Define(st, "/R").CreateIntensityAttr(1.0)
    light = _one_light(st)
    u = np.random.default_rng(0).random((64, 2))
    below = light.sample(np.tile([0, 0, -2.0], (64, 1)), u)
    above = light.sample(np.tile([0, 0, 2.0], (64, 1)), u)
    assert below.value.min() > 0 and above.value.max() == 0


def test_distant_and_dome():
    st = new_stage()
    UsdLux.DistantLight.Define(st, "/Sun")
    light = _one_light(st)
    assert isinstance(light, DistantLight)
    assert np.allclose(light.radiance, 50000.0)  # the UsdLux fallback intensity
    assert np.allclose(light.direction, [0, 0, 1])  # travels along -Z
    assert light.angle == pytest.approx(np.radians(0.53))
    st.RemovePrim("/Sun")
    UsdLux.DomeLight.Define(st, "/Dome").CreateColorAttr(Gf.Vec3f(0.2, 0.4, 0.8))
    light = _one_light(st)
    assert isinstance(light, DomeLight)
    assert np.allclose(light.radiance_along(np.array([[0, 1.0, 0]])), [0.2, 0.4, 0.8])


# lat-long DomeLight textures: tests/lights/test_dome.py


def test_unreadable_dome_texture_is_a_clear_error(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    UsdLux.DomeLight.Define(st, "/Dome").CreateTextureFileAttr(Sdf.AssetPath("./missing.exr"))
    with pytest.raises(BakeError, match="/Dome.*missing.exr"):
        read_scene(st)


def test_materials_preview_surface_display_color_and_fallback():
    st = new_stage()
    red = material(st, "/Red", (0.8, 0.1, 0.1), (0.0, 2.0, 0.0))
    quad(st, "/A", (0, 0, 0), 1.0, mat=red)
    q = quad(st, "/B", (5, 0, 0), 1.0)
    UsdGeom.PrimvarsAPI(q.GetPrim()).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant
    ).Set([Gf.Vec3f(0.2, 0.3, 0.4)])
    quad(st, "/C", (10, 0, 0), 1.0)
    scene = read_scene(st)
    by_prim = {scene.prim_paths[p]: (scene.albedo[i], scene.emission[i]) for i, p in enumerate(scene.prim_of)}
    assert np.allclose(by_prim["/A"][0], [0.8, 0.1, 0.1]) and np.allclose(by_prim["/A"][1], [0, 2, 0])
    assert np.allclose(by_prim["/B"][0], [0.2, 0.3, 0.4])
    assert np.allclose(by_prim["/C"][0], 0.18)


def _textured_quad(st, file):
    """A quad whose UsdPreviewSurface diffuseColor comes from a UsdUVTexture of `file`."""
    mat = UsdShade.Material.Define(st, "/M")
    surf = UsdShade.Shader.Define(st, "/M/Surf")
    surf.CreateIdAttr("UsdPreviewSurface")
    tx = UsdShade.Shader.Define(st, "/M/Tex")
    tx.CreateIdAttr("UsdUVTexture")
    tx.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    surf.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        tx.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    )
    mat.CreateSurfaceOutput().ConnectToSource(surf.ConnectableAPI(), "surface")
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    return tx


def test_texture_driven_diffuse_uses_mean(tmp_path):
    tex = tmp_path / "t.exr"
    img = np.zeros((4, 4, 3), np.float32)
    img[:, :2] = (1.0, 0.5, 0.0)
    out = oiio.ImageOutput.create(str(tex))
    out.open(str(tex), oiio.ImageSpec(4, 4, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()
    st = new_stage(str(tmp_path / "s.usda"))
    _textured_quad(st, "./t.exr")
    scene = read_scene(st)
    assert np.allclose(scene.albedo[0], [0.5, 0.25, 0.0])


def test_geom_subset_materials():
    st = new_stage()
    m = mesh(st, "/M", [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1), (2, 0, 0), (2, 0, 1)], [[0, 3, 2, 1], [1, 2, 5, 4]])
    sub = UsdGeom.Subset.CreateGeomSubset(m, "right", UsdGeom.Tokens.face, [1], "materialBind")
    UsdShade.MaterialBindingAPI.Apply(sub.GetPrim()).Bind(material(st, "/Green", (0, 1, 0)))
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(material(st, "/Red", (1, 0, 0)))
    scene = read_scene(st)
    assert len(scene.triangles) == 4
    assert np.allclose(scene.albedo[:2], [1, 0, 0]) and np.allclose(scene.albedo[2:], [0, 1, 0])


def test_triangulation_holes_orientation_and_degenerates():
    st = new_stage()
    m = mesh(
        st,
        "/M",
        [(0, 0, 0), (1, 0, 0), (1, 0, 1), (0, 0, 1), (0.5, 0, 2), (0, 0, 0)],
        [[0, 3, 2, 1], [3, 4, 2], [0, 5, 1]],
    )  # quad (up), triangle (up), zero-area triangle
    m.CreateHoleIndicesAttr([1])
    scene = read_scene(st)
    assert len(scene.triangles) == 2  # quad only: hole skipped, degenerate dropped
    assert np.allclose(scene.normals(), [0, 1, 0])
    m.CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    assert np.allclose(read_scene(st).normals(), [0, -1, 0])


def test_nan_points_are_skipped_with_a_warning():
    st = new_stage()
    mesh(st, "/Bad", [(0, 0, 0), (1, 0, 0), (float("nan"), 0, 1), (0, 0, 1)], [[0, 1, 2], [0, 1, 3]])
    scene = read_scene(st)
    assert len(scene.triangles) == 1
    assert any("/Bad" in w and "NaN" in w for w in scene.warnings)


def test_visibility_purpose_and_volumes_are_not_geometry():
    st = new_stage()
    cube(st, "/Seen")
    UsdGeom.Imageable(cube(st, "/Hidden", (3, 0, 0)).GetPrim()).MakeInvisible()
    g = cube(st, "/Guide", (6, 0, 0))
    g.CreatePurposeAttr(UsdGeom.Tokens.guide)
    cube(st, "/Render", (9, 0, 0)).CreatePurposeAttr(UsdGeom.Tokens.render)
    cube(st, "/Proxy", (12, 0, 0)).CreatePurposeAttr(UsdGeom.Tokens.proxy)
    vmesh = cube(st, "/VolumeMesh", (15, 0, 0))
    vmesh.GetPrim().AddAppliedSchema("LightVolumeAPI")
    scene = read_scene(st)
    assert sorted(set(scene.prim_paths)) == ["/Render", "/Seen"]
    assert [v.path for v in scene.volumes] == ["/VolumeMesh"]


def test_instance_proxies_and_point_instancer():
    st = new_stage()
    proto = st.DefinePrim("/Proto", "Xform")
    cube(st, "/Proto/Box", size=1.0)
    for i in range(2):
        inst = st.DefinePrim(f"/Inst{i}", "Xform")
        inst.GetReferences().AddInternalReference("/Proto")
        inst.SetInstanceable(True)
        UsdGeom.XformCommonAPI(inst).SetTranslate(Gf.Vec3d(10 * (i + 1), 0, 0))
    proto.SetSpecifier(Sdf.SpecifierClass)
    pi = UsdGeom.PointInstancer.Define(st, "/PI")
    cube(st, "/PI/Protos/Small", size=0.5)
    pi.CreatePrototypesRel().AddTarget("/PI/Protos/Small")
    pi.CreatePositionsAttr([Gf.Vec3f(0, 5, 0), Gf.Vec3f(0, 10, 0), Gf.Vec3f(0, 15, 0)])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    scene = read_scene(st)
    assert len(scene.triangles) == 12 * 5
    centres = sorted(
        tuple(np.round(scene.vertices[scene.triangles[scene.prim_of == k]].reshape(-1, 3).mean(0) + scene.origin, 6))
        for k in range(len(scene.prim_paths))
    )
    assert centres == sorted([(10.0, 0, 0), (20.0, 0, 0), (0, 5.0, 0), (0, 10.0, 0), (0, 15.0, 0)])


def test_volume_resolution_adaptive_and_explicit():
    st = new_stage(mpu=0.01)
    volume(st, "/V", size=(300, 100, 50))  # 3 m x 1 m x 0.5 m at 3 voxels/m
    volume(st, "/W", size=(1, 1, 1), resolution=(4, 5, 6))
    vols = {v.path: v for v in read_scene(st).volumes}
    assert vols["/V"].resolution == (9, 3, 2)
    assert vols["/W"].resolution == (4, 5, 6)


@pytest.mark.parametrize("res", [(0, 4, 4), (4, -1, 4)])
def test_bad_resolution_names_prim(res):
    st = new_stage()
    volume(st, "/Vol", resolution=res)
    with pytest.raises(BakeError, match="/Vol.*resolution"):
        read_scene(st)


def test_zero_scale_volume_names_prim():
    st = new_stage()
    volume(st, "/Flat", size=(1, 0, 1))
    with pytest.raises(BakeError, match="/Flat.*zero scale"):
        read_scene(st)


def test_lights_with_point_light_volume_api_are_left_out():
    st = new_stage()
    s = UsdLux.SphereLight.Define(st, "/S")
    s.GetPrim().AddAppliedSchema("PointLightVolumeAPI")
    UsdLux.SphereLight.Define(st, "/Baked")
    assert [l.path for l in read_scene(st).lights] == ["/Baked"]


def test_bake_frame_origin_near_volumes():
    st = new_stage()
    volume(st, "/V", centre=(50000.0, 10.0, -50000.0))
    cube(st, "/Box", centre=(50000.0, 10.0, -50000.0), size=4, inward=True)
    scene = read_scene(st)
    assert np.allclose(scene.origin, [50000.0, 10.0, -50000.0])
    assert np.abs(scene.vertices).max() <= 2.0 + 1e-9


def test_one_sided_light_facing_away_from_everything_is_culled():
    st = new_stage()
    volume(st, "/V", centre=(0, 0, 0), size=(2, 2, 2))
    cube(st, "/Box", centre=(0, 0, 0), size=1.0)
    place(UsdLux.RectLight.Define(st, "/Up"), translate=(0, 5, 0), rotate=(90, 0, 0))  # emits +Y: away
    place(UsdLux.RectLight.Define(st, "/Down"), translate=(0, 5, 0), rotate=(-90, 0, 0))  # emits -Y: toward
    assert [l.path for l in read_scene(st).lights] == ["/Down"]


def test_srgb_texture_is_decoded_before_the_mean(tmp_path):
    tex = tmp_path / "grey.png"
    out = oiio.ImageOutput.create(str(tex))
    out.open(str(tex), oiio.ImageSpec(2, 2, 3, oiio.UINT8))
    out.write_image(np.full((2, 2, 3), 128, np.uint8))
    out.close()
    st = new_stage(str(tmp_path / "s.usda"))
    tx = _textured_quad(st, "./grey.png")
    assert np.allclose(read_scene(st).albedo[0], ((128 / 255 + 0.055) / 1.055) ** 2.4, atol=1e-4)  # 0.216
    tx.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    assert np.allclose(read_scene(st).albedo[0], 128 / 255, atol=1e-4)


def test_point_instancer_proto_xform_mask_and_light_links():
    st = new_stage()
    pi = UsdGeom.PointInstancer.Define(st, "/PI")
    root = UsdGeom.Xform.Define(st, "/PI/Protos/P")
    UsdGeom.XformCommonAPI(root).SetTranslate(Gf.Vec3d(0, 10, 0))
    cube(st, "/PI/Protos/P/Box", size=1.0)
    pi.CreatePrototypesRel().AddTarget("/PI/Protos/P")
    pi.CreatePositionsAttr([Gf.Vec3f(0, 0, 0), Gf.Vec3f(5, 0, 0), Gf.Vec3f(10, 0, 0)])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    pi.InvisIds([1], Usd.TimeCode.Default())
    light = UsdLux.SphereLight.Define(st, "/L")
    coll = UsdLux.LightAPI(light).GetLightLinkCollectionAPI()
    coll.CreateExcludesRel().AddTarget("/Elsewhere")
    scene = read_scene(st)
    centres = sorted(
        tuple(np.round(scene.vertices[scene.triangles[scene.prim_of == k]].reshape(-1, 3).mean(0) + scene.origin, 6))
        for k in range(len(scene.prim_paths))
    )
    assert centres == [(0.0, 10.0, 0.0), (10.0, 10.0, 0.0)]  # proto root's xform once; id 1 hidden
    assert [l.path for l in scene.lights] == ["/L"]


def test_mirrored_rect_light_still_emits_along_its_minus_z():
    st = new_stage()
    r = UsdLux.RectLight.Define(st, "/R")
    UsdGeom.XformCommonAPI(r).SetScale(Gf.Vec3f(-1, 1, 1))
    light = _one_light(st)
    u = np.random.default_rng(0).random((64, 2))
    assert light.sample(np.tile([0, 0, -2.0], (64, 1)), u).value.min() > 0
    assert light.sample(np.tile([0, 0, 2.0], (64, 1)), u).value.max() == 0


def test_diffuse_multiplier_scales_the_bake():
    st = new_stage()
    s = UsdLux.SphereLight.Define(st, "/S")
    s.CreateDiffuseAttr(0.25)
    assert np.allclose(_one_light(st).radiance, 0.25)


def test_negative_face_counts_are_a_warning_not_a_crash():
    st = new_stage()
    mesh(st, "/Bad", [(0, 0, 0), (1, 0, 0), (0, 0, 1)], [])
    UsdGeom.Mesh(st.GetPrimAtPath("/Bad")).GetFaceVertexCountsAttr().Set([5, -2])
    UsdGeom.Mesh(st.GetPrimAtPath("/Bad")).GetFaceVertexIndicesAttr().Set([0, 1, 2])
    scene = read_scene(st)
    assert len(scene.triangles) == 0 and any("/Bad" in w for w in scene.warnings)
