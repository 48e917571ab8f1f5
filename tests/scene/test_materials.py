"""Materials: MaterialX and OpenPBR shade networks, node graphs, binding purposes and collections."""

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from tests.support.scenes import material, new_stage, quad
from usdlightvol.scene.scene import read_scene


def _mtlx_material(st, path, shader_id, inputs, graph=None):
    """A Material whose mtlx:surface is a shader of shader_id; inputs name -> value, or
    name -> ('graph', value) to feed it from a constant node inside a NodeGraph."""
    mat = UsdShade.Material.Define(st, path)
    sh = UsdShade.Shader.Define(st, path + "/Surface")
    sh.CreateIdAttr(shader_id)
    for name, value in inputs.items():
        if isinstance(value, tuple) and value[0] == "graph":
            ng = UsdShade.NodeGraph.Define(st, path + "/NG_" + name)
            c = UsdShade.Shader.Define(st, path + f"/NG_{name}/const")
            c.CreateIdAttr("ND_constant_color3")
            c.CreateInput("value", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*value[1]))
            out = ng.CreateOutput("out", Sdf.ValueTypeNames.Color3f)
            out.ConnectToSource(c.ConnectableAPI(), "out")
            sh.CreateInput(name, Sdf.ValueTypeNames.Color3f).ConnectToSource(out)
        elif isinstance(value, float):
            sh.CreateInput(name, Sdf.ValueTypeNames.Float).Set(value)
        else:
            sh.CreateInput(name, Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*value))
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.ConnectableAPI(), "out")
    return mat


def test_standard_surface_network_through_a_node_graph():
    st = new_stage()
    mat = _mtlx_material(
        st,
        "/M",
        "ND_standard_surface_surfaceshader",
        {"base": 0.5, "base_color": ("graph", (0.2, 0.4, 0.6)), "emission": 2.0, "emission_color": (1.0, 0.5, 0.0)},
    )
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    scene = read_scene(st)
    assert np.allclose(scene.albedo, [0.1, 0.2, 0.3])
    assert np.allclose(scene.emission, [2.0, 1.0, 0.0])
    assert any("diffuse layer only" in a for a in scene.approximations)


def test_open_pbr_surface_and_its_fallbacks():
    st = new_stage()
    mat = _mtlx_material(
        st,
        "/M",
        "ND_open_pbr_surface_surfaceshader",
        {"base_weight": 0.5, "emission_luminance": 3.0, "emission_color": (0.0, 1.0, 0.5)},
    )
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    scene = read_scene(st)
    assert np.allclose(scene.albedo, 0.5 * 0.8)  # base_color falls back to 0.8
    assert np.allclose(scene.emission, [0.0, 3.0, 1.5])


def test_full_purpose_binding_wins_over_all_purpose():
    st = new_stage()
    grey, red = material(st, "/Grey", (0.5, 0.5, 0.5)), material(st, "/Red", (0.8, 0.1, 0.1))
    blue = material(st, "/Blue", (0.1, 0.1, 0.8))
    q = quad(st, "/Q", (0, 0, 0), 1.0)
    api = UsdShade.MaterialBindingAPI.Apply(q.GetPrim())
    api.Bind(grey)
    api.Bind(blue, materialPurpose=UsdShade.Tokens.preview)
    assert np.allclose(read_scene(st).albedo, [0.5, 0.5, 0.5])  # preview binding ignored
    api.Bind(red, materialPurpose=UsdShade.Tokens.full)
    assert np.allclose(read_scene(st).albedo, [0.8, 0.1, 0.1])


def test_collection_binding_with_stronger_than_descendants():
    st = new_stage()
    grey, green = material(st, "/Grey", (0.5, 0.5, 0.5)), material(st, "/Green", (0.1, 0.7, 0.1))
    world = st.DefinePrim("/World", "Xform")
    q = quad(st, "/World/Q", (0, 0, 0), 1.0)
    UsdShade.MaterialBindingAPI.Apply(q.GetPrim()).Bind(grey)
    coll = Usd.CollectionAPI.Apply(world, "greens")
    coll.CreateIncludesRel().AddTarget("/World/Q")
    api = UsdShade.MaterialBindingAPI.Apply(world)
    api.Bind(coll, green, "greens", UsdShade.Tokens.weakerThanDescendants)
    assert np.allclose(read_scene(st).albedo, [0.5, 0.5, 0.5])  # the direct binding below wins
    api.Bind(coll, green, "greens", UsdShade.Tokens.strongerThanDescendants)
    assert np.allclose(read_scene(st).albedo, [0.1, 0.7, 0.1])


def test_unsupported_surface_is_counted_and_grey():
    st = new_stage()
    mat = _mtlx_material(st, "/M", "ND_gltf_pbr_surfaceshader", {"base_color": (1.0, 0.0, 0.0)})
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    scene = read_scene(st)
    assert np.allclose(scene.albedo, 0.18)
    assert (
        "1 material with an unsupported surface shader: baked with primvars:displayColor, else 0.18 grey"
        in scene.approximations
    )
    UsdGeom.Gprim(st.GetPrimAtPath("/Q")).CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.3, 0.4)])
    assert np.allclose(read_scene(st).albedo, [0.2, 0.3, 0.4])


def test_mtlx_image_node_without_st_is_its_mean_and_opacity_applies(tmp_path):
    import OpenImageIO as oiio

    img = np.zeros((2, 2, 3), np.float32)
    img[:, 0] = [1.0, 0.0, 0.0]
    img[:, 1] = [0.0, 1.0, 0.0]
    out = oiio.ImageOutput.create(str(tmp_path / "rg.exr"))
    out.open(str(tmp_path / "rg.exr"), oiio.ImageSpec(2, 2, 3, oiio.FLOAT))
    out.write_image(img)
    out.close()
    st = new_stage(str(tmp_path / "s.usda"))
    mat = _mtlx_material(st, "/M", "ND_standard_surface_surfaceshader", {"base": 1.0, "opacity": (0.5, 0.5, 0.5)})
    image = UsdShade.Shader.Define(st, "/M/Image")
    image.CreateIdAttr("ND_image_color3")
    image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./rg.exr"))
    sh = UsdShade.Shader(st.GetPrimAtPath("/M/Surface"))
    sh.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(image.ConnectableAPI(), "out")
    quad(st, "/Q", (0, 0, 0), 1.0, mat=mat)
    scene = read_scene(st)
    assert np.allclose(scene.albedo, [0.5, 0.5, 0.0])
    # no primvar st on the quad: the texture's mean; opacity 0.5 is applied (stochastic transmission)
    assert "1 textured prim without primvar 'st': textures taken as their mean" in scene.approximations
    assert scene.surface is not None and scene.surface.clear.all()
    assert not any("baked opaque" in a for a in scene.approximations)
