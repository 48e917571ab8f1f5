"""Surface response the bake needs: diffuse albedo and emitted radiance per face.

UsdPreviewSurface bound by material binding: inputs:diffuseColor (fallback 0.18) and
inputs:emissiveColor (radiance, nits; fallback 0).  A texture-driven input (UsdUVTexture) uses
the texture's mean (linear: sRGB-decoded for 8-bit or sourceColorSpace sRGB) times its scale plus bias.  With no material: primvars:displayColor, else
0.18 grey.  Albedo is clamped to [0, 1].
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from pxr import Usd, UsdShade

from . import textures

DEFAULT_ALBEDO = (0.18, 0.18, 0.18)


class MaterialReader:
    """Caches (albedo, emission) per material path."""

    def __init__(self, time):
        self.time = time
        self._cache: dict[str, tuple[np.ndarray, np.ndarray] | None] = {}
        self._mean = lru_cache(maxsize=None)(self._texture_mean)

    def response(self, material: UsdShade.Material) -> tuple[np.ndarray, np.ndarray] | None:
        key = str(material.GetPath())
        if key not in self._cache:
            self._cache[key] = self._read(material)
        return self._cache[key]

    def _read(self, material):
        shader = material.ComputeSurfaceSource()[0]
        if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
            return None
        albedo = self._input(shader, "diffuseColor", DEFAULT_ALBEDO)
        emission = self._input(shader, "emissiveColor", (0.0, 0.0, 0.0))
        return np.clip(albedo, 0.0, 1.0), np.maximum(emission, 0.0)

    def _input(self, shader: UsdShade.Shader, name: str, fallback) -> np.ndarray:
        inp = shader.GetInput(name)
        if not inp:
            return np.array(fallback, dtype=np.float64)
        attrs = inp.GetValueProducingAttributes()
        if not attrs:
            return np.array(fallback, dtype=np.float64)
        attr = attrs[0]
        if UsdShade.Output.IsOutput(attr):
            source = UsdShade.Shader(attr.GetPrim())
            if source.GetIdAttr().Get() == "UsdUVTexture":
                return self._texture_value(source, attr, fallback)
            return np.array(fallback, dtype=np.float64)
        value = attr.Get(self.time)
        if value is None:
            return np.array(fallback, dtype=np.float64)
        v = np.array(value, dtype=np.float64).reshape(-1)
        v = np.resize(v, 3) if v.size != 3 else v
        return np.where(np.isfinite(v), v, 0.0)

    def _texture_value(self, tex: UsdShade.Shader, output: Usd.Attribute, fallback) -> np.ndarray:
        owner = str(tex.GetPath())
        file_input = tex.GetInput("file")
        if not file_input or file_input.Get() is None or not file_input.Get().path:
            fb = tex.GetInput("fallback")
            return np.array(fb.Get()[:3], np.float64) if fb and fb.Get() is not None else np.array(fallback, np.float64)
        attr = file_input.GetAttr()
        path = textures.resolve(attr)
        space = tex.GetInput("sourceColorSpace")
        rgb = self._mean(path or attr.Get().path, owner, str(space.Get()) if space and space.Get() else "auto")
        scale = tex.GetInput("scale")
        bias = tex.GetInput("bias")
        s = np.array(scale.Get()[:3], np.float64) if scale and scale.Get() is not None else 1.0
        b = np.array(bias.Get()[:3], np.float64) if bias and bias.Get() is not None else 0.0
        value = rgb * s + b
        channel = output.GetBaseName()
        if channel in ("r", "g", "b", "a"):
            value = np.full(3, value[min("rgba".index(channel), 2)])
        return value

    @staticmethod
    def _texture_mean(path: str, owner: str, colour_space: str = "auto") -> np.ndarray:
        """Mean linear colour of a texture (sRGB decoded per UsdUVTexture's sourceColorSpace)."""
        return textures.read_rgb(path, owner, colour_space).reshape(-1, 3).mean(axis=0).astype(np.float64)
