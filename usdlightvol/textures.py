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


def read_rgb(path: str, owner: str) -> np.ndarray:
    """(H, W, 3) float32 linear RGB (grey replicated, alpha dropped); BakeError naming the
    file and the prim that uses it when it cannot be read."""
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise BakeError(f"{owner}: cannot read texture {path}: {oiio.geterror() or 'unknown error'}")
    try:
        pixels = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise BakeError(f"{owner}: cannot decode texture {path}")
    pixels = np.asarray(pixels, dtype=np.float32)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    if pixels.shape[2] == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    pixels = pixels[:, :, :3]
    return np.nan_to_num(pixels, nan=0.0, posinf=0.0, neginf=0.0)


def load_asset(attr, owner: str) -> np.ndarray:
    """Read the image an asset attribute points at; BakeError when missing or unreadable."""
    asset: Sdf.AssetPath = attr.Get()
    path = resolve(attr)
    if not path:
        raise BakeError(f"{owner}: texture file not found: {asset.path}")
    return read_rgb(path, owner)
