"""Surface response the bake needs: diffuse albedo and emitted radiance (nits) per material.

Surface shaders understood (USD shade networks, or MaterialX documents read with the MaterialX
library when USD could not compose them, matched by material name):

- UsdPreviewSurface: albedo = diffuseColor (fallback 0.18), emission = emissiveColor.
- MaterialX standard_surface (ND_standard_surface_surfaceshader): albedo = base x base_color
  (fallbacks 0.8, 1), emission = emission x emission_color (0, 1).
- OpenPBR surface (ND_open_pbr_surface_surfaceshader): albedo = base_weight x base_color
  (1, 0.8), emission = emission_luminance x emission_color (0, 1).

Only the diffuse layer is baked (specular, metalness, transmission ignored) and opacity is
counted but not applied yet (materials with opacity below 1, transmission or an
opacityThreshold bake opaque, and are counted).  Inputs are followed
through connections and node graphs: constants, textures (UsdUVTexture, MaterialX image and
tiledimage, taken as their mean linear colour times scale plus bias), convert, extract, dot,
multiply, add and mix nodes; any other upstream node gives the input's fallback and is counted.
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

from . import mtlx, textures
from .composition import MtlxArc
from .errors import BakeError
from .tally import Tally

log = logging.getLogger("usdlightvol")

DEFAULT_ALBEDO = (0.18, 0.18, 0.18)
FALLBACK = "baked with primvars:displayColor, else 0.18 grey"
MAX_DEPTH = 32                          # upstream nodes followed from one input

# surface models: id -> (albedo weight, albedo colour, emission weight, emission colour, opacity), each (name, fallback)
SURFACES = {
    "UsdPreviewSurface": (None, ("diffuseColor", DEFAULT_ALBEDO), None, ("emissiveColor", (0.0, 0.0, 0.0)),
                          ("opacity", 1.0)),
    "ND_standard_surface_surfaceshader": (("base", 0.8), ("base_color", (1.0, 1.0, 1.0)), ("emission", 0.0),
                                          ("emission_color", (1.0, 1.0, 1.0)), ("opacity", 1.0)),
    "ND_open_pbr_surface_surfaceshader": (("base_weight", 1.0), ("base_color", (0.8, 0.8, 0.8)),
                                          ("emission_luminance", 0.0), ("emission_color", (1.0, 1.0, 1.0)),
                                          ("geometry_opacity", 1.0)),
}
TRANSMISSION = {"ND_open_pbr_surface_surfaceshader": "transmission_weight"}   # else "transmission"
PASS_THROUGH = ("ND_convert_", "ND_dot_")
TEXTURE_NODES = ("ND_image_", "ND_tiledimage_")


@dataclass
class Response:
    albedo: np.ndarray                  # (3,) diffuse reflectance in [0, 1]
    emission: np.ndarray                # (3,) emitted radiance, nits
    opacity: float = 1.0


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

    def __post_init__(self):
        self._cache: dict[str, Response | None] = {}
        self._means: dict[tuple, np.ndarray | None] = {}

    # --- binding ---------------------------------------------------------------------------
    def bound(self, prim: Usd.Prim) -> Response | None:
        """The response of the material bound to prim for purpose full (else all-purpose); None
        when nothing usable is bound (the caller falls back to displayColor, else 0.18 grey)."""
        mat, rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)
        if mat:
            return self.response(mat)
        if rel:                                   # bound to a prim that does not exist: a .mtlx arc?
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
            self.tally.add(("{n} material without a surface shader: " + FALLBACK, "{n} materials without a surface "
                            "shader: " + FALLBACK))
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
            self._warn(f"{path}: no surfacematerial named {names[0]!r} in {arc.file} "
                       f"(it has {', '.join(mtlx.material_names(doc)) or 'none'})")
            return None
        return None

    # --- shading ---------------------------------------------------------------------------
    def _surface(self, node, material: str) -> Response | None:
        model = SURFACES.get(node.id)
        if model is None:
            self.tally.add(("{n} material with an unsupported surface shader: " + FALLBACK,
                            "{n} materials with an unsupported surface shader: " + FALLBACK))
            return None
        aw, ac, ew, ec, op = model
        albedo = self._port(node, *ac)
        if aw is not None:
            albedo = albedo * self._port(node, *aw)
        emission = self._port(node, *ec)
        if ew is not None:
            emission = emission * self._port(node, *ew)
        opacity = float(np.mean(self._port(node, *op)))
        if node.id != "UsdPreviewSurface":
            self.tally.add("{n} MaterialX material{s} baked as the diffuse layer only (specular, metalness, "
                           "transmission ignored)")
        transmission = float(np.mean(self._port(node, TRANSMISSION.get(node.id, "transmission"), 0.0)))
        if opacity < 1.0 or _threshold(node) > 0 or transmission > 0:
            self.tally.add("{n} material{s} with opacity, transmission or a cut-out threshold baked opaque")
        alb = np.clip(np.nan_to_num(np.resize(albedo, 3)), 0.0, 1.0)
        emi = np.maximum(np.nan_to_num(np.resize(emission, 3), posinf=0.0), 0.0)
        return Response(alb, emi, opacity)

    def _port(self, node, name: str, fallback) -> np.ndarray:
        fb = np.array(fallback, dtype=np.float64).reshape(-1)
        port = node.input(name)
        if port is None:
            return fb
        v = self._eval_port(port, fb, 0)
        return v if v is not None else fb

    def _eval_port(self, port, fallback: np.ndarray, depth: int) -> np.ndarray | None:
        r = port.resolve()
        if r is None:
            return None
        if r[0] == "value":
            v = r[1]
            return np.where(np.isfinite(v), v, 0.0) if isinstance(v, np.ndarray) else None
        _, up, output = r
        if depth >= MAX_DEPTH:
            return None
        return self._eval_node(up, output, fallback, depth + 1)

    def _in(self, node, name, fallback, depth):
        port = node.input(name)
        v = self._eval_port(port, fallback, depth) if port is not None else None
        return np.array(fallback, np.float64).reshape(-1) if v is None else v

    def _eval_node(self, node, output: str, fallback: np.ndarray, depth: int) -> np.ndarray | None:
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
            i = int(self._in(node, "index", [0.0], depth)[0])
            return v[min(max(i, 0), len(v) - 1):][:1]
        if nid.startswith("ND_multiply_"):
            return _bcast(self._in(node, "in1", [1.0], depth), self._in(node, "in2", [1.0], depth), np.multiply)
        if nid.startswith("ND_add_"):
            return _bcast(self._in(node, "in1", [0.0], depth), self._in(node, "in2", [0.0], depth), np.add)
        if nid.startswith("ND_mix_"):
            fg, bg = self._in(node, "fg", [0.0], depth), self._in(node, "bg", [0.0], depth)
            m = self._in(node, "mix", [0.0], depth)
            return _bcast(_bcast(fg, m, np.multiply), _bcast(bg, 1.0 - m, np.multiply), np.add)
        if nid.startswith(("UsdPrimvarReader_", "ND_geompropvalue_")):
            self.tally.add("{n} primvar reader{s} feeding a material input taken as its fallback")
            return self._in(node, "fallback" if nid.startswith("Usd") else "default", fallback, depth)
        self.tally.add("{n} unsupported shading node{s} (" + (nid or "no id") + ") taken as the input's fallback")
        return None

    def _uv_texture(self, node, output, fallback, depth):
        port = node.input("file")
        r = port.resolve() if port is not None else None
        colour_space = {"sRGB": "sRGB", "raw": "raw"}.get(_token(node, "sourceColorSpace"), "auto")
        rgba = self._texture(node.path, r[1] if r and r[0] == "value" else "", colour_space)
        if rgba is None:
            fb = node.input("fallback")
            v = self._eval_port(fb, fallback, depth) if fb is not None else None
            if v is None:
                return None
            rgba = np.concatenate([np.resize(v[:3], 3), [v[3] if len(v) > 3 else 1.0]])
        rgba = rgba * np.resize(self._in(node, "scale", [1.0, 1.0, 1.0, 1.0], depth), 4) \
            + np.resize(self._in(node, "bias", [0.0, 0.0, 0.0, 0.0], depth), 4)
        return _channel(rgba, output)

    def _mx_image(self, node, fallback, depth):
        port = node.input("file")
        r = port.resolve() if port is not None else None
        cs = port.colour_space().lower() if port is not None else ""
        colour_space = "sRGB" if "srgb" in cs else ("raw" if cs else "auto")
        rgba = self._texture(node.path, r[1] if r and r[0] == "value" else "", colour_space)
        if rgba is None:
            return self._in(node, "default", fallback, depth)
        kind = node.id.rsplit("_", 1)[-1]
        return rgba[:1] if kind == "float" else (rgba[:2] if kind == "vector2" else
                                                 (rgba if kind in ("color4", "vector4") else rgba[:3]))

    def _texture(self, owner: str, path: str, colour_space: str) -> np.ndarray | None:
        """Mean linear RGBA of a texture file; None (after a warning) when missing or unreadable."""
        key = (path, colour_space)
        if key in self._means:
            return self._means[key]
        mean = None
        if not path:
            pass
        elif "<UDIM>" in path.upper():
            self.tally.add("{n} UDIM texture{s} taken as the input's fallback (tiles not read yet)")
        elif path.startswith("\0missing:"):
            self._warn(f"{owner}: texture file not found: {path.replace(chr(0) + 'missing:', '')}; "
                       "using the input's fallback value")
        else:
            try:
                mean = textures.mean_rgba(path, owner, colour_space)
                self.tally.add(("{n} texture taken as its mean colour (not evaluated at hit points yet)",
                                "{n} textures taken as their mean colour (not evaluated at hit points yet)"))
            except BakeError as e:
                self._warn(f"{e}; using the input's fallback value")
        self._means[key] = mean
        return mean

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


def _token(node, name: str) -> str:
    inp = node.shader.GetInput(name) if hasattr(node, "shader") else None
    return str(inp.Get() or "") if inp else ""


def _bcast(a: np.ndarray, b, op) -> np.ndarray:
    a, b = np.asarray(a, np.float64).reshape(-1), np.asarray(b, np.float64).reshape(-1)
    if a.size != b.size:
        n = max(a.size, b.size)
        a = np.resize(a, n) if a.size == 1 else a[:n] if a.size >= n else np.resize(a, n)
        b = np.resize(b, n) if b.size == 1 else b[:n] if b.size >= n else np.resize(b, n)
    return op(a, b)


def _channel(rgba: np.ndarray, output: str) -> np.ndarray:
    if output in ("r", "g", "b", "a"):
        return rgba["rgba".index(output):][:1]
    return rgba[:3]
