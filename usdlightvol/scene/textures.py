"""Texture reads with OpenImageIO: lat-long dome maps, and material textures as mip pyramids
sampled at hit points (bilinear within a level, linear between levels; wrap modes, UDIM tiles)."""

from __future__ import annotations

import threading

import numpy as np
import OpenImageIO as oiio
from pxr import Sdf

from usdlightvol.errors import BakeError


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


def read_rgb(path: str, owner: str, colour_space: str = "auto", finite: bool = True) -> np.ndarray:
    """(H, W, 3) float32 linear RGB: read_rgba without its alpha."""
    return read_rgba(path, owner, colour_space, finite)[:, :, :3]


def read_rgba(path: str, owner: str, colour_space: str = "auto", finite: bool = True) -> np.ndarray:
    """(H, W, 4) float32 linear RGBA (grey replicated, alpha 1 if absent); BakeError naming the
    file and the prim that uses it when it cannot be read.  colour_space (UsdUVTexture's
    sourceColorSpace): 'sRGB' decodes; 'raw' keeps the stored values; 'auto' decodes 8-bit
    files with colour (not single-channel ones, nor those whose header says linear) and keeps
    float ones.  Alpha is never decoded; colour is read straight (unassociated), as stored.
    finite: NaN and Inf colour values of float files read as 0 (False: kept, for the caller to
    count and report)."""
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(path, config)
    if inp is None:
        raise BakeError(f"{owner}: cannot read texture {path}: {oiio.geterror() or 'unknown error'}")
    try:
        spec = inp.spec()
        declared = str(spec.getattribute("oiio:ColorSpace") or "").lower()
        eight_bit = spec.format == oiio.TypeDesc(oiio.UINT8)
        pixels = inp.read_image(oiio.UINT8 if eight_bit else oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None:
        raise BakeError(f"{owner}: cannot decode texture {path}")
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        pixels = pixels[:, :, None]
    nch = pixels.shape[2]
    decode = colour_space == "sRGB" or (colour_space == "auto" and eight_bit and nch > 1 and "linear" not in declared)
    out = np.empty(pixels.shape[:2] + (4,), np.float32)
    colour = pixels[:, :, :1] if nch <= 2 else pixels[:, :, :3]
    alpha = pixels[:, :, 1 if nch == 2 else 3] if nch == 2 or nch >= 4 else None
    if eight_bit:  # 8-bit: a table lookup per texel, in bands of rows
        levels = np.arange(256, dtype=np.float64) / 255.0
        lut, lut_a = (srgb_to_linear(levels) if decode else levels).astype(np.float32), levels.astype(np.float32)
        for r in range(0, out.shape[0], ROW_BAND):
            band = slice(r, r + ROW_BAND)
            out[band, :, :3] = lut[colour[band]]
            out[band, :, 3] = 1.0 if alpha is None else lut_a[alpha[band]]
    else:
        rgb = colour.astype(np.float32)
        if finite:
            rgb = np.nan_to_num(rgb, nan=0.0, posinf=0.0, neginf=0.0)
        out[:, :, :3] = srgb_to_linear(rgb) if decode else rgb
        out[:, :, 3] = 1.0 if alpha is None else np.nan_to_num(alpha)
    return out


def load_asset(attr, owner: str) -> np.ndarray:
    """Read the image an asset attribute points at, NaN and Inf kept (a light's texture: the
    caller reports them); BakeError when missing or unreadable."""
    asset: Sdf.AssetPath = attr.Get()
    path = resolve(attr)
    if not path:
        raise BakeError(f"{owner}: texture file not found: {asset.path}")
    return read_rgb(path, owner, finite=False)


# --------------------------------------------------------------------------------------------
# Textures sampled at hit points: images read once into mip pyramids, sampled vectorised

MAX_SIZE = 2048  # textures larger than this on a side are read at this size (finest mip)
ROW_BAND = 128  # rows decoded per step (bounds the temporaries of an 8-bit decode)
WRAPS = ("repeat", "clamp", "mirror", "black")
_OIIO_WRAPS = {"periodic": "repeat", "clamp": "clamp", "mirror": "mirror", "black": "black"}


class Image:
    """One image file as a mip pyramid of (H, W, 4) float16 linear RGBA levels (level 0 the
    finest, at most MAX_SIZE on a side; each level a 2x2 box filter of the one above, down to
    1x1), with its float64 mean RGBA and the wrap modes its header declares (OpenImageIO's
    "wrapmodes", None when absent).  The file is read once for its mean; `prepare(width)`
    reads it again and keeps only the levels a filter at least `width` wide reads (so a bake
    holds a texture at the resolution its voxels resolve, one full-size image at a time)."""

    def __init__(self, path: str, owner: str, colour_space: str = "auto"):
        rgba = read_rgba(path, owner, colour_space)
        h, w = rgba.shape[:2]
        self.mean = rgba.sum(axis=0, dtype=np.float64).sum(axis=0) / (h * w)  # row sums: no float64 copy
        del rgba
        sides = [(h, w)]
        while max(sides[-1]) > 1:
            sh, sw = sides[-1]
            sides.append((max(1, (sh + 1) // 2), max(1, (sw + 1) // 2)))
        self._skip = next(i for i, sw in enumerate(sides) if max(sw) <= MAX_SIZE)  # halvings to MAX_SIZE
        self._size = max(sides[self._skip])
        self.nlevels = len(sides) - self._skip
        self.wrapmodes = _wrapmodes(path)
        self._source = (path, owner, colour_space)
        self.levels: list[np.ndarray | None] | None = None
        self._lock = threading.Lock()

    @property
    def size(self) -> int:
        """Larger side of the finest level (texels)."""
        return self._size

    def prepare(self, width: float = 0.0) -> None:
        """Build the pyramid from the level a filter `width` (uv units) wide reads (once)."""
        with self._lock:
            if self.levels is not None:
                return
            keep = min(int(np.floor(np.log2(max(width * self.size, 1.0)))), self.nlevels - 1)
            rgba = read_rgba(*self._source)
            levels: list[np.ndarray | None] = []
            for i in range(self._skip + self.nlevels):
                if i > 0:
                    rgba = _half(rgba)
                if i >= self._skip:
                    levels.append(np.clip(rgba, -65504, 65504).astype(np.float16) if i - self._skip >= keep else None)
            self.levels = levels

    def sample(self, uv: np.ndarray, wrap_s: str, wrap_t: str, footprint: np.ndarray | float = 0.0) -> np.ndarray:
        """(N, 4) float64 RGBA at texture coordinates uv (N, 2) (USD convention: (0, 0) is the
        image's bottom-left corner, (1, 1) its top-right), bilinear within a mip level and
        linear between the two levels around log2(footprint x size), footprint being the
        filter width in uv units (0: the finest level).  Wrap modes: repeat, clamp, mirror,
        black (0 outside [0, 1])."""
        n = len(uv)
        if self.levels is None:
            self.prepare(0.0)
        levels = self.levels
        assert levels is not None  # prepare built them
        lod = np.log2(np.maximum(np.asarray(footprint, np.float64) * self.size, 1.0)) * np.ones(n)
        finest = next(i for i, lv in enumerate(levels) if lv is not None)
        lod = np.clip(lod, finest, len(levels) - 1)
        lo = np.floor(lod).astype(np.int64)
        f = lod - lo
        out = np.zeros((n, 4))
        for level in np.unique(lo):
            idx = np.nonzero(lo == level)[0]
            a = _bilinear(_built(levels[level]), uv[idx], wrap_s, wrap_t)
            fi = f[idx]
            if level + 1 < len(levels) and np.any(fi > 0):
                b = _bilinear(_built(levels[level + 1]), uv[idx], wrap_s, wrap_t)
                a = a + fi[:, None] * (b - a)
            out[idx] = a
        return out


def _built(level: np.ndarray | None) -> np.ndarray:
    """A mip level at or above the finest one prepare kept (those below it are None)."""
    assert level is not None, "a mip level finer than the ones prepared"
    return level


def _half(a: np.ndarray) -> np.ndarray:
    """2x2 box-filtered half-size image (odd sides repeat their last row or column)."""
    if a.shape[0] % 2 and a.shape[0] > 1:
        a = np.concatenate([a, a[-1:]], axis=0)
    if a.shape[1] % 2 and a.shape[1] > 1:
        a = np.concatenate([a, a[:, -1:]], axis=1)
    a = a.astype(np.float32, copy=False)
    if a.shape[0] > 1:
        a = 0.5 * (a[0::2] + a[1::2])
    if a.shape[1] > 1:
        a = 0.5 * (a[:, 0::2] + a[:, 1::2])
    return a


def _wrap(i: np.ndarray, n: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """(index in [0, n), weight multiplier 0/1) of integer texel indices i under a wrap mode."""
    if mode == "clamp":
        return np.clip(i, 0, n - 1), np.ones(len(i))
    if mode == "mirror":
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m), np.ones(len(i))
    if mode == "black":
        inside = (i >= 0) & (i < n)
        return np.clip(i, 0, n - 1), inside.astype(np.float64)
    return np.mod(i, n), np.ones(len(i))


def _bilinear(img: np.ndarray, uv: np.ndarray, wrap_s: str, wrap_t: str) -> np.ndarray:
    """(N, 4) bilinear lookup in one level (texel centres at (i + 0.5) / W; row 0 is the top, v = 1)."""
    h, w = img.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    xa, wa = _wrap(x0, w, wrap_s)
    xb, wb = _wrap(x0 + 1, w, wrap_s)
    ya, va = _wrap(y0, h, wrap_t)
    yb, vb = _wrap(y0 + 1, h, wrap_t)
    top = img[ya, xa] * (wa * va)[:, None] * (1 - fx) + img[ya, xb] * (wb * va)[:, None] * fx
    bot = img[yb, xa] * (wa * vb)[:, None] * (1 - fx) + img[yb, xb] * (wb * vb)[:, None] * fx
    return (top * (1 - fy) + bot * fy).astype(np.float64)


class TextureFile:
    """A texture file, or a `<UDIM>` set of tiles (tile 1001 + floor(u) + 10 floor(v) holds
    uv in [floor(u), floor(u) + 1) x [floor(v), floor(v) + 1), sampled with clamp inside each
    tile; coordinates on a missing tile read 0)."""

    def __init__(self, images: dict[int, Image], udim: bool, path: str):
        self.images, self.udim, self.path = images, udim, path
        weights = np.array([img.size**2 for img in images.values()], np.float64)
        means = np.array([img.mean for img in images.values()])
        self.mean = (means * weights[:, None]).sum(axis=0) / weights.sum()

    def prepare(self, width: float = 0.0) -> None:
        """Read the images' mip levels a filter `width` (uv units) wide needs (Image.prepare)."""
        for img in self.images.values():
            img.prepare(width)

    def sample(self, uv: np.ndarray, wrap_s: str, wrap_t: str, footprint) -> np.ndarray:
        """(N, 4) float64 linear RGBA at uv (N, 2); see Image.sample.  Wrap modes
        'useMetadata' take the file's declared modes (black when it declares none)."""
        uv = np.asarray(uv, np.float64)
        fp = np.broadcast_to(np.asarray(footprint, np.float64), (len(uv),))
        if not self.udim:
            img = next(iter(self.images.values()))
            ws, wt = _resolve_wrap(wrap_s, img, 0), _resolve_wrap(wrap_t, img, 1)
            return img.sample(uv, ws, wt, fp)
        out = np.zeros((len(uv), 4))
        fu, fv = np.floor(uv[:, 0]), np.floor(uv[:, 1])
        tile = (1001 + fu + 10 * fv).astype(np.int64)
        ok = (fu >= 0) & (fu < 10) & (fv >= 0)
        for t in np.unique(tile[ok]):
            tile_img = self.images.get(int(t))
            if tile_img is None:
                continue
            idx = np.nonzero(ok & (tile == t))[0]
            local = uv[idx] - np.stack([fu[idx], fv[idx]], axis=1)
            out[idx] = tile_img.sample(local, "clamp", "clamp", fp[idx])
        return out


def _resolve_wrap(mode: str, img: Image, axis: int) -> str:
    if mode in WRAPS:
        return mode
    return img.wrapmodes[axis] if img.wrapmodes else "black"


def udim_tiles(pattern: str) -> dict[int, str]:
    """{tile number: file} for a path with a `<UDIM>` token (case-insensitive), tiles 1001-1100
    found on disk."""
    import glob
    import os
    import re

    m = re.search("<udim>", pattern, re.IGNORECASE)
    if not m:
        return {}
    head, tail = pattern[: m.start()], pattern[m.end() :]
    out = {}
    for f in glob.glob(glob.escape(head) + "[0-9][0-9][0-9][0-9]" + glob.escape(tail)):
        num = f[len(head) : len(head) + 4]
        if num.isdigit() and 1001 <= int(num) <= 1100 and os.path.isfile(f):
            out[int(num)] = f
    return out


def _wrapmodes(path: str) -> tuple[str, str] | None:
    inp = oiio.ImageInput.open(path)
    if inp is None:
        return None
    try:
        value = str(inp.spec().getattribute("wrapmodes") or "")
    finally:
        inp.close()
    modes = [_OIIO_WRAPS.get(m.strip()) for m in value.split(",")] if value else []
    if len(modes) == 1:
        modes = modes * 2
    if len(modes) != 2:
        return None
    s, t = modes
    return (s, t) if s and t else None


def load_texture(path: str, owner: str, colour_space: str = "auto") -> TextureFile:
    """A TextureFile for a resolved path (or a `<UDIM>` pattern); BakeError naming the file and
    owner when it (or every tile) cannot be read."""
    if "<udim>" in path.lower():
        tiles = udim_tiles(path)
        if not tiles:
            raise BakeError(f"{owner}: no UDIM tiles found for {path}")
        images = {t: Image(f, owner, colour_space) for t, f in tiles.items()}
        return TextureFile(images, True, path)
    return TextureFile({0: Image(path, owner, colour_space)}, False, path)
