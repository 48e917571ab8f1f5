"""Guides beside a bake: probe points in the volume's local space and a UsdVol.Volume of the VDB."""

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdVol

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume
from usdlightvol.views import guides

RES = (4, 3, 5)


@pytest.fixture()
def baked(tmp_path):
    """A room with a solid block (some voxels inside it are invalid), baked into lit.usda."""
    st = new_stage(str(tmp_path / "room.usda"))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
    cube(st, "/World/Solid", centre=(0, -1.0, 0), size=1.9)
    light = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(light).SetTranslate((0, 1.5, 0))
    light.CreateRadiusAttr(0.2)
    light.CreateIntensityAttr(20.0)
    vol = volume(st, "/World/Vol", centre=(0.1, 0, 0), size=(3.9, 3.6, 3.9), resolution=RES)
    UsdGeom.XformCommonAPI(vol).SetRotate((0, 30, 0))
    st.GetRootLayer().Save()
    out = tmp_path / "lit.usda"
    usdlightvol.bake(
        str(tmp_path / "room.usda"), output=str(out), samples=32, probes=False
    )  # guides authored by the tests
    return out


def _author(out, probes=True):
    layer = Sdf.Layer.FindOrOpen(str(out))
    st = Usd.Stage.Open(layer)
    prim = st.GetPrimAtPath("/World/Vol")
    asset = prim.GetAttribute(schema.VDB_FILE).Get()
    data = vdb.read(asset.resolvedPath)
    world = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())).reshape(4, 4)
    paths = guides.author_guides(
        layer, "/World/Vol", data["resolution"], data["L0"], data["validity"], asset.path, probes=probes, world=world
    )
    layer.Save()
    return paths, data, world


def _validation_errors(stage):
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return {
        (e.GetName(), e.GetMessage())
        for e in ctx.Validate(stage)
        if e.GetType() in (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)
    }


def test_probe_points_sit_on_the_voxel_centres(baked):
    paths, data, world = _author(baked)
    st = Usd.Stage.Open(str(baked))
    pts = UsdGeom.Points(st.GetPrimAtPath("/World/Vol/Probes"))
    assert pts and "/World/Vol/Probes" in paths
    assert UsdGeom.Imageable(pts).ComputePurpose() == UsdGeom.Tokens.guide
    p = np.array(pts.GetPointsAttr().Get(), np.float64)
    assert len(p) == int(np.prod(RES)) == len(data["L0"])
    m = np.array(pts.ComputeLocalToWorldTransform(Usd.TimeCode.Default())).reshape(4, 4)
    expect = LightVolume("/World/Vol", world, RES).centres_world()
    assert np.allclose(p @ m[:3, :3] + m[3, :3], expect, atol=1e-4)
    widths = np.array(pts.GetWidthsAttr().Get())
    assert len(widths) == len(p) and np.all(widths > 0) and np.all(widths < 1.0 / max(RES))
    colour = UsdGeom.PrimvarsAPI(pts).GetPrimvar("displayColor")
    assert colour.GetInterpolation() == UsdGeom.Tokens.vertex
    c = np.array(colour.Get())
    invalid = data["validity"] < 0.5
    assert invalid.any() and not invalid.all()
    assert np.allclose(c[invalid], guides.INVALID_COLOUR)
    assert np.all(c[~invalid] >= 0) and np.all(c[~invalid] <= 1) and c[~invalid].std() > 0


def test_grids_volume_reads_the_vdb_in_world_space(baked):
    _author(baked)
    st = Usd.Stage.Open(str(baked))
    prim = st.GetPrimAtPath("/World/Vol/Grids")
    vol = UsdVol.Volume(prim)
    assert vol and UsdGeom.Imageable(vol).ComputePurpose() == UsdGeom.Tokens.guide
    fields = vol.GetFieldPaths()
    assert {k: str(v) for k, v in fields.items()} == {n: f"/World/Vol/Grids/{n}" for n in guides.FIELDS}
    vdb_path = st.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath
    grids = vdb.read(vdb_path)["grids"]
    for name, path in fields.items():
        asset = UsdVol.OpenVDBAsset(st.GetPrimAtPath(path))
        assert asset.GetFilePathAttr().Get().resolvedPath == vdb_path
        assert asset.GetFieldNameAttr().Get() == name and name in grids
    xf = UsdGeom.Xformable(prim)
    assert xf.GetResetXformStack()
    assert np.allclose(np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode.Default())), np.eye(4))


def test_guides_validate_cleanly_and_are_not_geometry(baked):
    before = _validation_errors(Usd.Stage.Open(str(baked)))
    scene_before = read_scene(Usd.Stage.Open(str(baked)))
    _author(baked)
    st = Usd.Stage.Open(str(baked))
    after = _validation_errors(st)
    assert after - before == set()
    scene = read_scene(st)
    assert len(scene.triangles) == len(scene_before.triangles) and not scene.warnings
    # the validators do run: a mistyped attribute on the guide is reported
    spec = Sdf.CreatePrimInLayer(st.GetSessionLayer(), "/World/Vol/Probes")
    Sdf.AttributeSpec(spec, "widths", Sdf.ValueTypeNames.Double).default = 1.0
    assert any("widths" in msg for _, msg in _validation_errors(st) - before)


def test_without_probes_and_sizes_checked(baked):
    paths, data, _ = _author(baked, probes=False)
    st = Usd.Stage.Open(str(baked))
    assert not st.GetPrimAtPath("/World/Vol/Probes") and st.GetPrimAtPath("/World/Vol/Grids")
    with pytest.raises(ValueError, match="voxels"):
        guides.author_guides(Sdf.Layer.CreateAnonymous(), "/V", (2, 2, 2), np.zeros((7, 3)), np.ones(7), "./v.vdb")


def test_bake_authors_guides_and_can_leave_out_the_probes(tmp_path, baked):
    st = Usd.Stage.Open(str(baked))
    assert not st.GetPrimAtPath("/World/Vol/Probes")  # probes=False in the fixture
    grids = st.GetPrimAtPath("/World/Vol/Grids")
    assert grids and grids.GetTypeName() == "Volume"
    out = tmp_path / "with_probes.usda"
    usdlightvol.bake(str(tmp_path / "room.usda"), output=str(out), samples=8)
    st = Usd.Stage.Open(str(out))
    probes = UsdGeom.Points(st.GetPrimAtPath("/World/Vol/Probes"))
    res = st.GetPrimAtPath("/World/Vol").GetAttribute("lightVolume:bakedResolution").Get()
    assert len(probes.GetPointsAttr().Get()) == res[0] * res[1] * res[2]
    assert probes.GetPurposeAttr().Get() == UsdGeom.Tokens.guide
