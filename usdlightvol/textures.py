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


def mean_rgba(path: str, owner: str, colour_space: str = "auto") -> np.ndarray:
    """(4,) float64 mean linear RGBA of an image (alpha 1 when it has none; colour decoded as in
    read_rgb, alpha never); BakeError naming the file and owner when it cannot be read."""
    rgba = read_rgba(path, owner, colour_space)
    return rgba.reshape(-1, 4).mean(axis=0, dtype=np.float64)


def read_rgb(path: str, owner: str, colour_space: str = "auto") -> np.ndarray:
    """(H, W, 3) float32 linear RGB: read_rgba without its alpha."""
    return read_rgba(path, owner, colour_space)[:, :, :3]


def read_rgba(path: str, owner: str, colour_space: str = "auto") -> np.ndarray:
    """(H, W, 4) float32 linear RGBA (grey replicated, alpha 1 if absent); BakeError naming the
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
    nch = pixels.shape[2]
    alpha = pixels[:, :, 3:4] if nch >= 4 else (pixels[:, :, 1:2] if nch == 2 else np.ones_like(pixels[:, :, :1]))
    rgb = np.repeat(pixels[:, :, :1], 3, axis=2) if nch <= 2 else pixels[:, :, :3]
    rgb = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
    rgb = srgb_to_linear(rgb) if decode else rgb
    return np.concatenate([rgb, np.nan_to_num(alpha)], axis=2).astype(np.float32)


def load_asset(attr, owner: str) -> np.ndarray:
    """Read the image an asset attribute points at; BakeError when missing or unreadable."""
    asset: Sdf.AssetPath = attr.Get()
    path = resolve(attr)
    if not path:
        raise BakeError(f"{owner}: texture file not found: {asset.path}")
    return read_rgb(path, owner)
