"""Texture reads with OpenImageIO: lat-long dome maps and mean colours of material textures."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
from pxr import Sdf

from .errors import BakeError


def resolve(attr, time=None) -> str:
    """The resolved file path of an asset attribute ('' when unresolved)."""
    value = attr.Get() if time is None else attr.Get(time)
    if value is None:
        return ""
    return value.resolvedPath or ""


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def read_rgb(path: str, owner: str, colour_space: str = "auto") -> np.ndarray:
    """(H, W, 3) float32 linear RGB (grey replicated, alpha dropped); BakeError naming the
    file and the prim that uses it when it cannot be read.  colour_space (UsdUVTexture's
    sourceColorSpace): 'sRGB' decodes; 'raw' keeps the stored values; 'auto' decodes 8-bit
    files (unless their header says linear) and keeps float ones."""
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise BakeError(f"{owner}: cannot read texture {path}: {oiio.geterror() or 'unknown error'}")
    try:
        spec = inp.spec()
        declared = str(spec.getattribute("oiio:ColorSpace") or "").lower()
        eight_bit = spec.format == oiio.TypeDesc(oiio.UINT8)
        pixels = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    decode = colour_space == "sRGB" or (colour_space == "auto" and eight_bit and "linear" not in declared)
    if pixels is None:
        raise BakeError(f"{owner}: cannot decode texture {path}")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.shape[2] == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    pixels = np.nan_to_num(pixels[:, :, :3], nan=0.0, posinf=0.0, neginf=0.0)
    return srgb_to_linear(pixels).astype(np.float32) if decode else pixels


def load_asset(attr, owner: str) -> np.ndarray:
    """Read the image an asset attribute points at; BakeError when missing or unreadable."""
    asset: Sdf.AssetPath = attr.Get()
    path = resolve(attr)
    if not path:
        raise BakeError(f"{owner}: texture file not found: {asset.path}")
    return read_rgb(path, owner)
