"""Small stages built by the tests: the package's authoring helpers (usdlightvol.usd.author),
textured materials and quads, images, and SH probes baked directly at world points (probe_sh,
shared with the benches in bench/cases.py)."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

import usdlightvol  # noqa: F401  (registers the schema)
from tests.support.bench import cases
from usdlightvol.usd.author import cube, material, mesh, new_stage, place, quad, volume

__all__ = [
    "cube",
    "material",
    "mesh",
    "new_stage",
    "place",
    "probe_sh",
    "quad",
    "textured_material",
    "uv_quad",
    "volume",
    "write_image",
]


probe_sh = cases.probe_sh  # SH baked directly at world points (bench/cases.py)


def write_image(path, pixels, fmt=oiio.FLOAT):
    """pixels: (H, W, C), row 0 the top of the image."""
    pixels = np.asarray(pixels)
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.attribute("oiio:UnassociatedAlpha", 1)  # store the colour as given, not un-premultiplied
    out.open(str(path), spec)
    out.write_image(pixels)
    out.close()


def textured_material(
    st,
    path,
    file,
    *,
    output="diffuseColor",
    wrap=None,
    colour_space=None,
    transform=None,
    varname="st",
    threshold=None,
    alpha_to_opacity=False,
    diffuse=None,
):
    """A UsdPreviewSurface whose `output` input reads `file` (rgb) through a primvar reader
    (and a UsdTransform2d when transform = (rotation, scale, translation))."""
    mat = UsdShade.Material.Define(st, path)
    sh = UsdShade.Shader.Define(st, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    if diffuse is not None:
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    reader = UsdShade.Shader.Define(st, path + "/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set(varname)
    coord = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    if transform is not None:
        xf = UsdShade.Shader.Define(st, path + "/Transform")
        xf.CreateIdAttr("UsdTransform2d")
        xf.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(coord)
        xf.CreateInput("rotation", Sdf.ValueTypeNames.Float).Set(transform[0])
        xf.CreateInput("scale", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*transform[1]))
        xf.CreateInput("translation", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(*transform[2]))
        coord = xf.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    tex = UsdShade.Shader.Define(st, path + "/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(file))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(coord)
    if wrap is not None:
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap[0])
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap[1])
    if colour_space is not None:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(colour_space)
    if alpha_to_opacity:
        sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(tex.ConnectableAPI(), "a")
    else:
        sh.CreateInput(output, Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    if threshold is not None:
        sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(threshold)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def uv_quad(st, path, corners, uvs, mat, interpolation="faceVarying", indices=None, varname="st", up=True):
    """A one-face quad with corner positions `corners` (4, 3) and texture coordinates."""
    m = UsdGeom.Mesh.Define(st, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in corners])
    m.CreateFaceVertexCountsAttr([4])
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3] if up else [0, 3, 2, 1])
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar(varname, Sdf.ValueTypeNames.TexCoord2fArray, interpolation)
    pv.Set(Vt.Vec2fArray([Gf.Vec2f(*map(float, t)) for t in uvs]))
    if indices is not None:
        pv.SetIndices(Vt.IntArray(list(indices)))
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    return m
