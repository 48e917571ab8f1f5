"""Tolerant composition: unloadable arcs and .mtlx documents are warnings; strict makes them errors."""

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdLux, UsdShade

import usdlightvol
from tests.support.scenes import material, new_stage, quad, volume
from usdlightvol import BakeError
from usdlightvol.scene.scene import read_scene
from usdlightvol.usd.stage import open_stage

MTLX = """<?xml version="1.0"?>
<materialx version="1.38">
  <nodegraph name="NG_Red">
    <constant name="c" type="color3"><input name="value" type="color3" value="0.9, 0.1, 0.2" /></constant>
    <output name="base_color_output" type="color3" nodename="c" />
  </nodegraph>
  <standard_surface name="SR_Red" type="surfaceshader">
    <input name="base" type="float" value="0.5" />
    <input name="base_color" type="color3" nodegraph="NG_Red" output="base_color_output" />
  </standard_surface>
  <surfacematerial name="M_Red" type="material">
    <input name="surfaceshader" type="surfaceshader" nodename="SR_Red" />
  </surfacematerial>
</materialx>
"""


def _stage_with_arcs(tmp_path):
    """A bakeable scene, a .mtlx reference (bound, chess-set style), a missing reference and a missing payload."""
    (tmp_path / "red.mtlx").write_text(MTLX)
    st = new_stage(str(tmp_path / "scene.usda"))
    volume(st, "/Vol", (0, 0.5, 0), (1, 1, 1), resolution=(2, 2, 2))
    q = quad(st, "/Floor", (0, 0, 0), 2.0)
    looks = st.DefinePrim("/Looks", "Scope")
    looks.GetReferences().AddReference("./red.mtlx", "/MaterialX/Materials")
    st.DefinePrim("/Broken", "Xform").GetReferences().AddReference("./nothere.usda", "/X")
    st.DefinePrim("/Heavy", "Xform").GetPayloads().AddPayload("./gone_payload.usdc")
    rel = UsdShade.MaterialBindingAPI.Apply(q.GetPrim()).GetDirectBindingRel()
    rel.SetTargets([Sdf.Path("/Looks/M_Red")])
    d = UsdLux.DistantLight.Define(st, "/Sun")
    d.CreateIntensityAttr(1.0)
    d.AddRotateXOp().Set(-90.0)
    st.Save()
    return tmp_path / "scene.usda"


def test_mtlx_reference_and_missing_reference_are_one_warning_each_and_the_stage_bakes(tmp_path):
    path = _stage_with_arcs(tmp_path)
    st = open_stage(str(path))
    scene = read_scene(st)
    arcs = [w for w in scene.warnings if w.startswith(("/Looks:", "/Broken:", "/Heavy:"))]
    assert len(arcs) == 3 and len(scene.warnings) == 3
    assert any(w.startswith("/Heavy: payload") and "gone_payload.usdc" in w for w in arcs)
    assert any(w.startswith("/Looks: reference") and "red.mtlx" in w for w in arcs)
    assert any(w.startswith("/Broken: reference") and "nothere.usda" in w for w in arcs)
    # the bound material comes from the .mtlx document: base x base_color
    assert np.allclose(scene.albedo, [0.45, 0.05, 0.1])
    assert any("MaterialX documents" in a for a in scene.approximations)
    result = usdlightvol.bake(str(path), samples=16, output=str(tmp_path / "out.usda"))
    assert result.voxels == 8
    # the sun lights the floor: every voxel sees light reflected by the red floor below
    assert all(np.all(np.isfinite(v.mean_L0)) and v.mean_L0[0] > v.mean_L0[1] for v in result.volumes)


def test_strict_makes_composition_errors_fatal(tmp_path):
    path = _stage_with_arcs(tmp_path)
    with pytest.raises(BakeError, match="scene.usda: does not compose"):
        open_stage(str(path), strict=True)
    st = open_stage(str(path))
    with pytest.raises(BakeError, match="does not compose"):
        read_scene(st, strict=True)


def test_missing_sublayer_stays_an_error(tmp_path):
    (tmp_path / "a.usda").write_text("#usda 1.0\n(\n subLayers = [@./gone.usda@]\n)\n")
    with pytest.raises(BakeError, match="a.usda.*gone.usda"):
        open_stage(str(tmp_path / "a.usda"))


def _textured(st, path, file):
    mat = material(st, "/M", diffuse=(0.3, 0.3, 0.3))
    sh = UsdShade.Shader(st.GetPrimAtPath("/M/Surface"))
    tex = UsdShade.Shader.Define(st, "/M/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.1, 0.6, 0.2, 1.0))
    sh.GetInput("diffuseColor").ConnectToSource(tex.ConnectableAPI(), "rgb")
    quad(st, path, (0, 0, 0), 1.0, mat=mat)


def test_missing_texture_is_a_warning_and_the_fallback(tmp_path):
    st = new_stage(str(tmp_path / "t.usda"))
    _textured(st, "/Q", "./nowhere.png")
    scene = read_scene(st)
    assert np.allclose(scene.albedo, [0.1, 0.6, 0.2])
    assert any(w.startswith("/M/Tex") and "nowhere.png" in w for w in scene.warnings)
    with pytest.raises(BakeError, match="/M/Tex.*nowhere.png"):
        read_scene(st, strict=True)


def test_material_prim_referencing_a_mtlx_material_by_its_target_path(tmp_path):
    """`def Material "Paint" (references = @red.mtlx@</MaterialX/Materials/M_Red>)`: the
    arc's target names the document's material even though the USD prim is called otherwise."""
    (tmp_path / "red.mtlx").write_text(MTLX)
    st = new_stage(str(tmp_path / "m.usda"))
    mat = UsdShade.Material.Define(st, "/Looks/Paint")
    mat.GetPrim().GetReferences().AddReference("./red.mtlx", "/MaterialX/Materials/M_Red")
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    scene = read_scene(st)
    assert np.allclose(scene.albedo, [0.45, 0.05, 0.1])
    assert [w for w in scene.warnings if w.startswith("/Looks/Paint: reference to MaterialX document @red.mtlx@")]


def test_unknown_mtlx_material_name_warns_with_the_names_it_has(tmp_path):
    (tmp_path / "red.mtlx").write_text(MTLX)
    st = new_stage(str(tmp_path / "m.usda"))
    st.DefinePrim("/Looks", "Scope").GetReferences().AddReference("./red.mtlx", "/MaterialX/Materials")
    q = quad(st, "/Q", (0, 0, 0), 1.0)
    UsdShade.MaterialBindingAPI.Apply(q.GetPrim()).GetDirectBindingRel().SetTargets([Sdf.Path("/Looks/M_Blue")])
    scene = read_scene(st)
    assert any("M_Blue" in w and "M_Red" in w for w in scene.warnings)
    assert np.allclose(scene.albedo, 0.18)


def test_reference_to_a_missing_prim_is_a_warning(tmp_path):
    (tmp_path / "part.usda").write_text('#usda 1.0\ndef Xform "Part" {}\n')
    (tmp_path / "s.usda").write_text('#usda 1.0\ndef Xform "A" (prepend references = @./part.usda@</Nope>) {}\n')
    scene = read_scene(open_stage(str(tmp_path / "s.usda")))
    assert len(scene.warnings) == 1
    assert scene.warnings[0].startswith("/A: reference target prim not found") and "</Nope>" in scene.warnings[0]


def test_malformed_mtlx_document_is_a_warning(tmp_path):
    path = _stage_with_arcs(tmp_path)
    (tmp_path / "red.mtlx").write_text("<materialx version=")
    scene = read_scene(open_stage(str(path)))
    assert any("red.mtlx: cannot read MaterialX document" in w for w in scene.warnings)
    assert np.allclose(scene.albedo, 0.18)


def test_udim_texture_without_tiles_is_a_warning_and_the_fallback(tmp_path):
    """UDIM tiles are read now (tests/scene/test_textures_at_hits.py); a pattern with no tile on disk
    is a missing texture: a warning and the input's fallback."""
    st = new_stage(str(tmp_path / "t.usda"))
    _textured(st, "/Q", "./tiles.<UDIM>.png")
    scene = read_scene(st)
    assert np.allclose(scene.albedo, [0.1, 0.6, 0.2])
    assert any(w.startswith("/M/Tex: no UDIM tiles found") for w in scene.warnings)
    with pytest.raises(BakeError, match="/M/Tex: no UDIM tiles found"):
        read_scene(st, strict=True)
