"""Surface response the bake needs: diffuse albedo and emitted radiance (nits) per material.

Surface shaders understood (USD shade networks, or MaterialX documents read with the MaterialX
library when USD could not compose them, matched by material name):

- UsdPreviewSurface: albedo = diffuseColor (fallback 0.18), emission = emissiveColor.
- MaterialX standard_surface (ND_standard_surface_surfaceshader): albedo = base x base_color
  (fallbacks 0.8, 1), emission = emission x emission_color (0, 1).
- OpenPBR surface (ND_open_pbr_surface_surfaceshader): albedo = base_weight x base_color
  (1, 0.8), emission = emission_luminance x emission_color (0, 1).

Only the diffuse layer is baked (specular, metalness, transmission ignored).  Opacity
(opacity, geometry_opacity) and UsdPreviewSurface's opacityThreshold are applied to rays by
trace.py (cut-outs and stochastic transmission, see surface.py).  Inputs become expression
trees (surface.py) evaluated at each hit: constants, textures (UsdUVTexture with its st
through UsdPrimvarReader_float2 varname and UsdTransform2d, wrapS/T, scale, bias,
sourceColorSpace and `<UDIM>` tiles; MaterialX image and tiledimage with their address
modes), convert, extract, dot, multiply, add and mix nodes; any other upstream node gives
the input's fallback and is counted.  Response.albedo / emission are those trees with each
texture at its image mean (the per-triangle constants the emitters' pdf uses).
A material with no surface shader or an unsupported one is counted, and its prims use
primvars:displayColor, else 0.18 grey, as with no material.
A missing or unreadable texture is a warning and the input's fallback (a BakeError when strict).
Binding resolution is UsdShade's ComputeBoundMaterial with purpose `full` (falling back to the
all-purpose binding), which honours collection bindings and bindMaterialAs strength.  Albedo
is clamped to [0, 1].
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from pxr import Sdf, Usd, UsdShade

from usdlightvol.errors import BakeError
from usdlightvol.scene import mtlx, surface, textures
from usdlightvol.scene.tally import Tally
from usdlightvol.usd.composition import MtlxArc

log = logging.getLogger("usdlightvol")

DEFAULT_ALBEDO = (0.18, 0.18, 0.18)
FALLBACK = "baked with primvars:displayColor, else 0.18 grey"
MAX_DEPTH = 32  # upstream nodes followed from one input

# surface models: id -> (albedo weight, albedo colour, emission weight, emission colour, opacity), each (name, fallback)
SURFACES = {
    "UsdPreviewSurface": (
        None,
        ("diffuseColor", DEFAULT_ALBEDO),
        None,
        ("emissiveColor", (0.0, 0.0, 0.0)),
        ("opacity", 1.0),
    ),
    "ND_standard_surface_surfaceshader": (
        ("base", 0.8),
        ("base_color", (1.0, 1.0, 1.0)),
        ("emission", 0.0),
        ("emission_color", (1.0, 1.0, 1.0)),
        ("opacity", 1.0),
    ),
    "ND_open_pbr_surface_surfaceshader": (
        ("base_weight", 1.0),
        ("base_color", (0.8, 0.8, 0.8)),
        ("emission_luminance", 0.0),
        ("emission_color", (1.0, 1.0, 1.0)),
        ("geometry_opacity", 1.0),
    ),
}
TRANSMISSION = {"ND_open_pbr_surface_surfaceshader": "transmission_weight"}  # else "transmission"
PASS_THROUGH = ("ND_convert_", "ND_dot_")
TEXTURE_NODES = ("ND_image_", "ND_tiledimage_")


@dataclass
class Response:
    albedo: np.ndarray  # (3,) diffuse reflectance in [0, 1] (textures as their mean)
    emission: np.ndarray  # (3,) emitted radiance, nits (textures as their mean)
    opacity: float = 1.0  # mean opacity
    material: surface.Material | None = None  # per-hit inputs; None: constant and opaque
    varname: str = "st"  # the primvar its textures read


# --------------------------------------------------------------------------------------------
# USD shade networks as nodes with ports (the MaterialX adapter in mtlx.py has the same shape)


class UsdPort:
    def __init__(self, inp: UsdShade.Input, time):
        self.inp, self.time = inp, time

    def resolve(self):
        attrs = self.inp.GetValueProducingAttributes()
        if not attrs:
            return None
        attr = attrs[0]
        if UsdShade.Output.IsOutput(attr):
            return "node", UsdNode(UsdShade.Shader(attr.GetPrim()), self.time), attr.GetBaseName()
        value = attr.Get(self.time)
        if value is None:
            return None
        if isinstance(value, Sdf.AssetPath):
            return "value", value.resolvedPath or ("\0missing:" + value.path if value.path else "")
        try:
            return "value", np.array(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None

    def colour_space(self) -> str:
        attrs = self.inp.GetValueProducingAttributes()
        return str(attrs[0].GetColorSpace() or "") if attrs else ""


class UsdNode:
    def __init__(self, shader: UsdShade.Shader, time):
        self.shader, self.time = shader, time
        self.id = str(shader.GetIdAttr().Get() or "") if shader else ""
        self.path = str(shader.GetPath())

    def input(self, name: str) -> UsdPort | None:
        inp = self.shader.GetInput(name)
        return UsdPort(inp, self.time) if inp else None


# --------------------------------------------------------------------------------------------


@dataclass
class MaterialReader:
    """Caches a Response (or None: no supported surface) per material, and counts what it
    approximated in `tally`; warnings go to `warnings`."""

    time: object = Usd.TimeCode.Default()
    warnings: list[str] = field(default_factory=list)
    strict: bool = False
    mtlx_arcs: list[MtlxArc] = field(default_factory=list)
    tally: Tally = field(default_factory=Tally)

    def __post_init__(self) -> None:
        self._cache: dict[str, Response | None] = {}
        self._files: dict[tuple, textures.TextureFile | None] = {}
        self._varnames: list[str] = []

    # --- binding ---------------------------------------------------------------------------
    def bound(self, prim: Usd.Prim) -> Response | None:
        """The response of the material bound to prim for purpose full (else all-purpose); None
        when nothing usable is bound (the caller falls back to displayColor, else 0.18 grey)."""
        mat, rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        if mat:
            return self.response(mat)
        if rel:  # bound to a prim that does not exist: a .mtlx arc?
            target = UsdShade.MaterialBindingAPI.GetResolvedTargetPathFromBindingRel(rel)
            if not target.isEmpty:
                return self._by_path(str(target), prim)
        return None

    def response(self, material: UsdShade.Material) -> Response | None:
        return self._by_path(str(material.GetPath()), material.GetPrim())

    def _by_path(self, key: str, user: Usd.Prim) -> Response | None:
        if key not in self._cache:
            self._cache[key] = self._read(key, user)
        return self._cache[key]

    def _read(self, path: str, user: Usd.Prim) -> Response | None:
        prim = user.GetStage().GetPrimAtPath(path)
        if prim and prim.IsA(UsdShade.Material):
            shader = _surface_shader(UsdShade.Material(prim), self.time)
            if shader is not None:
                return self._surface(shader, path)
        doc_surface = self._mtlx_surface(path)
        if doc_surface is not None:
            self.tally.add("{n} material{s} read from MaterialX documents with the MaterialX library")
            return self._surface(doc_surface, path)
        if prim and prim.IsA(UsdShade.Material):
            self.tally.add(
                (
                    "{n} material without a surface shader: " + FALLBACK,
                    "{n} materials without a surface shader: " + FALLBACK,
                )
            )
        return None

    def _mtlx_surface(self, path: str):
        """The surface shader for material `path` from a .mtlx arc on it or on an ancestor."""
        sdf = Sdf.Path(path)
        for arc in sorted(self.mtlx_arcs, key=lambda a: -len(a.prim)):
            base = Sdf.Path(arc.prim)
            if not sdf.HasPrefix(base) or not arc.file:
                continue
            try:
                doc = mtlx.read_document(arc.file)
            except BakeError as e:
                self._warn(str(e))
                return None
            names = [sdf.name]
            if sdf == base and arc.target:
                names.insert(0, Sdf.Path(arc.target).name)
            for name in names:
                node = mtlx.find_surface(doc, arc.file, name)
                if node is not None:
                    return node
            self._warn(
                f"{path}: no surfacematerial named {names[0]!r} in {arc.file} "
                f"(it has {', '.join(mtlx.material_names(doc)) or 'none'})"
            )
            return None
        return None

    # --- shading ---------------------------------------------------------------------------
    def _surface(self, node, material: str) -> Response | None:
        model = SURFACES.get(node.id)
        if model is None:
            self.tally.add(
                (
                    "{n} material with an unsupported surface shader: " + FALLBACK,
                    "{n} materials with an unsupported surface shader: " + FALLBACK,
                )
            )
            return None
        self._varnames = []
        aw, ac, ew, ec, op = model
        albedo = self._port(node, *ac)
        if aw is not None:
            albedo = surface.op("multiply", [albedo, self._port(node, *aw)])
        emission = self._port(node, *ec)
        if ew is not None:
            emission = surface.op("multiply", [emission, self._port(node, *ew)])
        opacity = self._port(node, *op)
        if node.id != "UsdPreviewSurface":
            self.tally.add(
                "{n} MaterialX material{s} baked as the diffuse layer only (specular, metalness, transmission ignored)"
            )
        transmission = float(np.mean(self._port(node, TRANSMISSION.get(node.id, "transmission"), 0.0).mean()))
        if transmission > 0:
            self.tally.add("{n} material{s} with transmission baked without it (opacity and cut-outs are applied)")
        albedo, emission = surface.resize(albedo, 3), surface.resize(emission, 3)
        mat = surface.Material(albedo, emission, opacity, _threshold(node))
        if not mat.opaque:
            self.tally.add(
                "{n} material{s} with opacityThreshold cut-outs (rays pass where opacity is under it)"
                if mat.threshold > 0
                else "{n} material{s} with opacity under 1 traced as stochastic transmission"
            )
        if len(set(self._varnames)) > 1:
            self.tally.add(
                f"{{n}} material{{s}} reading several texture coordinate sets: all read {self._varnames[0]!r}"
            )
        alb = surface.albedo_of(np.resize(albedo.mean(), 3))
        emi = surface.emission_of(np.resize(emission.mean(), 3))
        keep = mat.textured or not mat.opaque
        return Response(
            alb,
            emi,
            float(np.mean(opacity.mean())),
            mat if keep else None,
            self._varnames[0] if self._varnames else "st",
        )

    def _port(self, node, name: str, fallback) -> surface.Expr:
        fb = surface.Const(fallback)
        port = node.input(name)
        if port is None:
            return fb
        v = self._eval_port(port, fb.value, 0)
        return v if v is not None else fb

    def _eval_port(self, port, fallback: np.ndarray, depth: int) -> surface.Expr | None:
        r = port.resolve()
        if r is None:
            return None
        if r[0] == "value":
            v = r[1]
            return surface.Const(np.where(np.isfinite(v), v, 0.0)) if isinstance(v, np.ndarray) else None
        _, up, output = r
        if depth >= MAX_DEPTH:
            return None
        return self._eval_node(up, output, fallback, depth + 1)

    def _in(self, node, name, fallback, depth) -> surface.Expr:
        port = node.input(name)
        v = self._eval_port(port, fallback, depth) if port is not None else None
        return surface.Const(fallback) if v is None else v

    def _eval_node(self, node, output: str, fallback: np.ndarray, depth: int) -> surface.Expr | None:
        nid = node.id
        if nid == "UsdUVTexture":
            return self._uv_texture(node, output, fallback, depth)
        if nid.startswith(TEXTURE_NODES):
            return self._mx_image(node, fallback, depth)
        if nid.startswith("ND_constant_"):
            return self._in(node, "value", fallback, depth)
        if nid.startswith(PASS_THROUGH):
            return self._in(node, "in", fallback, depth)
        if nid.startswith("ND_extract_"):
            v = self._in(node, "in", fallback, depth)
            i = int(self._in(node, "index", [0.0], depth).mean()[0])
            return surface.op("extract", [v], i)
        if nid.startswith("ND_multiply_"):
            return surface.op("multiply", [self._in(node, "in1", [1.0], depth), self._in(node, "in2", [1.0], depth)])
        if nid.startswith("ND_add_"):
            return surface.op("add", [self._in(node, "in1", [0.0], depth), self._in(node, "in2", [0.0], depth)])
        if nid.startswith("ND_mix_"):
            return surface.op(
                "mix",
                [
                    self._in(node, "fg", [0.0], depth),
                    self._in(node, "bg", [0.0], depth),
                    self._in(node, "mix", [0.0], depth),
                ],
            )
        if nid.startswith(("UsdPrimvarReader_", "ND_geompropvalue_")):
            self.tally.add("{n} primvar reader{s} feeding a material input taken as its fallback")
            return self._in(node, "fallback" if nid.startswith("Usd") else "default", fallback, depth)
        self.tally.add("{n} unsupported shading node{s} (" + (nid or "no id") + ") taken as the input's fallback")
        return None

    # --- textures --------------------------------------------------------------------------
    def _coord(self, node, name: str, depth: int) -> surface.Coord:
        """The texture coordinates feeding input `name`: a primvar reader (its varname), a
        UsdTransform2d of one, MaterialX texcoord / geompropvalue nodes; unconnected: the
        primvar 'st' (UsdUVTexture's authored constant st when it has one)."""
        port = node.input(name)
        r = port.resolve() if port is not None else None
        if r is None:
            return self._primvar("st")
        if r[0] == "value":
            v = r[1]
            if (
                isinstance(v, np.ndarray)
                and v.size >= 2
                and (not isinstance(port, UsdPort) or port.inp.GetAttr().HasAuthoredValue())
            ):
                return surface.ConstCoord((float(v[0]), float(v[1])))
            return self._primvar("st")
        _, up, _ = r
        nid = up.id
        if depth >= MAX_DEPTH:
            return self._primvar("st")
        if nid == "UsdTransform2d":
            inner = self._coord(up, "in", depth + 1)
            rot = float(self._in(up, "rotation", [0.0], depth).mean()[0])
            sc = np.resize(self._in(up, "scale", [1.0, 1.0], depth).mean(), 2)
            tr = np.resize(self._in(up, "translation", [0.0, 0.0], depth).mean(), 2)
            return surface.Transform2d(inner, rot, (float(sc[0]), float(sc[1])), (float(tr[0]), float(tr[1])))
        if nid.startswith("UsdPrimvarReader_") or nid.startswith("ND_geompropvalue_"):
            key = "varname" if nid.startswith("Usd") else "geomprop"
            return self._primvar(_text(up, key) or "st")
        if nid.startswith("ND_texcoord_"):
            return self._primvar("st")
        self.tally.add("{n} unsupported texture coordinate node{s} (" + (nid or "no id") + ") read as primvar st")
        return self._primvar("st")

    def _primvar(self, name: str) -> surface.Coord:
        self._varnames.append(name)
        return surface.PrimvarCoord(name)

    def _uv_texture(self, node, output, fallback, depth):
        port = node.input("file")
        r = port.resolve() if port is not None else None
        colour_space = {"sRGB": "sRGB", "raw": "raw"}.get(_token(node, "sourceColorSpace"), "auto")
        tex = self._texture(node.path, _file(port, r), colour_space)
        scale = np.resize(self._in(node, "scale", [1.0, 1.0, 1.0, 1.0], depth).mean(), 4)
        bias = np.resize(self._in(node, "bias", [0.0, 0.0, 0.0, 0.0], depth).mean(), 4)
        pick = ("rgba".index(output),) if output in ("r", "g", "b", "a") else (0, 1, 2)
        if tex is None:
            fb = node.input("fallback")
            v = self._eval_port(fb, fallback, depth) if fb is not None else None
            if v is None:
                return None
            v = np.asarray(v.mean())
            rgba = np.concatenate([np.resize(v[:3], 3), [v[3] if len(v) > 3 else 1.0]])
            return surface.Const((rgba * scale + bias)[list(pick)])
        wrap_s = _token(node, "wrapS") or "useMetadata"
        wrap_t = _token(node, "wrapT") or "useMetadata"
        return surface.Texture(tex, self._coord(node, "st", depth), wrap_s, wrap_t, scale, bias, pick)

    def _mx_image(self, node, fallback, depth):
        port = node.input("file")
        r = port.resolve() if port is not None else None
        cs = port.colour_space().lower() if port is not None else ""
        colour_space = "sRGB" if "srgb" in cs else ("raw" if cs else "auto")
        tex = self._texture(node.path, _file(port, r), colour_space)
        if tex is None:
            return self._in(node, "default", fallback, depth)
        kind = node.id.rsplit("_", 1)[-1]
        pick = (
            (0,)
            if kind == "float"
            else ((0, 1) if kind == "vector2" else ((0, 1, 2, 3) if kind in ("color4", "vector4") else (0, 1, 2)))
        )
        modes = {"periodic": "repeat", "clamp": "clamp", "mirror": "mirror", "constant": "black"}
        wrap_s = modes.get(_text(node, "uaddressmode"), "repeat")
        wrap_t = modes.get(_text(node, "vaddressmode"), "repeat")
        coord = self._coord(node, "texcoord", depth)
        if node.id.startswith("ND_tiledimage_"):
            tiling = np.resize(self._in(node, "uvtiling", [1.0, 1.0], depth).mean(), 2)
            offset = np.resize(self._in(node, "uvoffset", [0.0, 0.0], depth).mean(), 2)
            coord = surface.Transform2d(
                coord, 0.0, (float(tiling[0]), float(tiling[1])), (-float(offset[0]), -float(offset[1]))
            )
        return surface.Texture(tex, coord, wrap_s, wrap_t, np.ones(4), np.zeros(4), pick)

    def _texture(self, owner: str, path: str, colour_space: str) -> textures.TextureFile | None:
        """The texture file (read once per path and colour space); None (after a warning) when
        missing or unreadable."""
        key = (path, colour_space)
        if key in self._files:
            return self._files[key]
        tex = None
        if not path:
            pass
        elif path.startswith("\0missing:"):
            self._warn(
                f"{owner}: texture file not found: {path.replace(chr(0) + 'missing:', '')}; "
                "using the input's fallback value"
            )
        else:
            try:
                tex = textures.load_texture(path, owner, colour_space)
                self.tally.add(
                    "{n} texture file{s} read for lookups at hit points (bilinear, mip level from the voxel size)"
                )
                if tex.udim:
                    self.tally.add("{n} UDIM texture set{s} read (" + str(len(tex.images)) + " tiles)")
            except BakeError as e:
                self._warn(f"{e}; using the input's fallback value")
        self._files[key] = tex
        return tex

    def _warn(self, msg: str) -> None:
        if self.strict:
            raise BakeError(msg.split("; using the input's fallback value")[0])
        if msg not in self.warnings:
            self.warnings.append(msg)
            log.warning(msg)


def _surface_shader(material: UsdShade.Material, time):
    """The material's surface shader node, preferring the MaterialX render context."""
    for context in ("mtlx", ""):
        shader = material.ComputeSurfaceSource(context)[0]
        if shader and UsdNode(shader, time).id in SURFACES:
            return UsdNode(shader, time)
    for context in ("mtlx", ""):
        shader = material.ComputeSurfaceSource(context)[0]
        if shader:
            return UsdNode(shader, time)
    return None


def _threshold(node) -> float:
    port = node.input("opacityThreshold")
    r = port.resolve() if port is not None else None
    return float(r[1][0]) if r and r[0] == "value" and isinstance(r[1], np.ndarray) and r[1].size else 0.0


def _file(port, r) -> str:
    """The resolved texture path of a file input ('\\0missing:...' when unresolved); `<UDIM>`
    patterns (which USD does not resolve) anchored to the layer that authors them."""
    if not r or r[0] != "value" or isinstance(r[1], np.ndarray):
        return ""
    path = r[1]
    if "<udim>" in path.lower() and path.startswith("\0missing:") and isinstance(port, UsdPort):
        attrs = port.inp.GetValueProducingAttributes()
        stack = attrs[0].GetPropertyStack(Usd.TimeCode.Default()) if attrs else []
        raw = path[len("\0missing:") :]
        return Sdf.ComputeAssetPathRelativeToLayer(stack[0].layer, raw) if stack else raw
    return path


def _text(node, name: str) -> str:
    """A string or token input's value, through connections to interface inputs ('' when absent)."""
    port = node.input(name)
    if port is None:
        return ""
    if isinstance(port, UsdPort):
        attrs = port.inp.GetValueProducingAttributes()
        value = attrs[0].Get(port.time) if attrs and not UsdShade.Output.IsOutput(attrs[0]) else None
        return str(value) if isinstance(value, str) else ""
    return str(port.inp.getValueString() or "")


def _token(node, name: str) -> str:
    inp = node.shader.GetInput(name) if hasattr(node, "shader") else None
    return str(inp.Get() or "") if inp else ""
