"""The stage's 3D atlas: every volume's three RGBA textures packed as islands, one EXR file.

Textures per volume (conventions of the reference system):
    0: L0.r  L0.g  L0.b  L1r.z        1: L1r.x L1g.x L1b.x L1g.z        2: L1r.y L1g.y L1b.y L1b.z
Each island has one voxel of padding (edge voxels copied outwards).  Greedy 3D packing, largest
first, candidate corners at the far faces of placed islands, keeping the candidate with the
smallest atlas bounding volume (a few orders and tie-breaks are tried, the tightest kept; the
fill ratio, island texels / atlas texels, is Atlas.fill_ratio); at most 2048 texels per axis;
identical islands stored once.
UVW bounds lie on texel faces: island at p (padded corner), size w, atlas size W:
uvwMin = (p + 1) / W, uvwScale = w / W, so voxel centres land on texel centres.

OpenEXR has no 3D images: the atlas (W, H, D) is stored as a 2D half-float RGBA image W wide
and H * D high, slice z occupying rows [z H, (z + 1) H).  Header attributes
usdlightvol:atlasSize (W, H, D) and usdlightvol:layout say so.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field

import numpy as np
import OpenImageIO as oiio

from usdlightvol.errors import BakeError

log = logging.getLogger("usdlightvol")

MAX_AXIS = 2048
HALF_MAX = 65504.0
LAYOUT = "slices z stacked along y: row = y + z * H"


def textures(L0: np.ndarray, L1: np.ndarray) -> list[np.ndarray]:
    """Three (N, 4) arrays for L0 (N, 3) and L1 (N, 3 channels, 3 axes)."""
    r, g, b = L1[:, 0], L1[:, 1], L1[:, 2]
    return [
        np.column_stack([L0, r[:, 2]]),
        np.column_stack([r[:, 0], g[:, 0], b[:, 0], g[:, 2]]),
        np.column_stack([r[:, 1], g[:, 1], b[:, 1], b[:, 2]]),
    ]


def untextures(t0: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `textures` (on arrays with a trailing channel axis of 4)."""
    L0 = t0[..., :3]
    r = np.stack([t1[..., 0], t2[..., 0], t0[..., 3]], axis=-1)
    g = np.stack([t1[..., 1], t2[..., 1], t1[..., 3]], axis=-1)
    b = np.stack([t1[..., 2], t2[..., 2], t2[..., 3]], axis=-1)
    return L0, np.stack([r, g, b], axis=-2)


@dataclass
class Island:
    data: np.ndarray  # (Rz, Ry, Rx, 4) float32
    position: np.ndarray | None = None  # padded corner (x, y, z) in the atlas

    @property
    def size(self) -> np.ndarray:
        rz, ry, rx, _ = self.data.shape
        return np.array([rx, ry, rz])


def _greedy(sizes: list[np.ndarray], order: list[int], axes: tuple[int, int, int]):
    """One greedy packing in the given order; ties of the bounding volume are broken by the
    extent along axes[0], then axes[1], then the corner's coordinate sum.  None if it fails."""
    placed_pos: list[np.ndarray] = []
    placed_size: list[np.ndarray] = []
    positions: list[np.ndarray | None] = [None] * len(sizes)
    candidates = [np.zeros(3, np.int64)]
    extent = np.zeros(3, np.int64)
    for i in order:
        s = np.asarray(sizes[i], np.int64)
        best, best_key = None, None
        P = np.array(placed_pos) if placed_pos else np.zeros((0, 3), np.int64)
        S = np.array(placed_size) if placed_size else np.zeros((0, 3), np.int64)
        for c in candidates:
            hi = c + s
            if np.any(hi > MAX_AXIS):
                continue
            if len(P) and np.any(np.all((c < P + S) & (P < hi), axis=1)):
                continue
            ext = np.maximum(extent, hi)
            key = (int(np.prod(ext)), int(ext[axes[0]]), int(ext[axes[1]]), int(c.sum()))
            if best_key is None or key < best_key:
                best, best_key = c, key
        if best is None:
            return None
        positions[i] = best
        placed_pos.append(best)
        placed_size.append(s)
        extent = np.maximum(extent, best + s)
        candidates = [c for c in candidates if not np.array_equal(c, best)]
        for axis in range(3):
            c = best.copy()
            c[axis] += s[axis]
            candidates.append(c)
    return positions, extent


GREEDY_MAX = 64  # boxes the greedy packer places (its cost grows as the cube of the count)


def _shelves(sizes: list[np.ndarray], width: int, depth: int):
    """Shelf packing in linear time: boxes sorted by height (y), then depth (z), laid along x in
    rows of at most `width`, rows stacked along z up to `depth`, then a new slab above (y).
    None if it does not fit in MAX_AXIS."""
    order = sorted(range(len(sizes)), key=lambda i: (-int(sizes[i][1]), -int(sizes[i][2]), -int(sizes[i][0]), i))
    positions: list[np.ndarray] = [np.zeros(3, np.int64)] * len(sizes)
    x = y = z = row_depth = slab_height = 0
    for i in order:
        sx, sy, sz = (int(v) for v in sizes[i])
        if x + sx > width:  # the row is full: the next one behind it
            x, z, row_depth = 0, z + row_depth, 0
        if z + sz > depth:  # the slab is full: the next one above it
            x, z, row_depth, y, slab_height = 0, 0, 0, y + slab_height, 0
        positions[i] = np.array([x, y, z], np.int64)
        x += sx
        row_depth, slab_height = max(row_depth, sz), max(slab_height, sy)
    extent = np.max([p + np.asarray(s, np.int64) for p, s in zip(positions, sizes)], axis=0)
    if np.any(extent > MAX_AXIS):
        return None
    return positions, extent


def pack(sizes: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
    """Positions (x, y, z) for padded boxes of the given sizes, and the atlas size.

    Up to GREEDY_MAX boxes: greedy, largest first (by volume, or by longest side), candidate
    corners at the far faces of placed boxes, each placement keeping the smallest bounding
    volume; the variants (two orders x three tie-breaking axes) are all tried and the tightest
    atlas is kept.  More boxes (a scene of thousands of small volumes): shelves (_shelves) of a
    few footprints about the cube root of the boxes' total volume, the tightest kept; linear in
    the count after the sort."""
    if len(sizes) > GREEDY_MAX:
        return _pack_shelves(sizes)
    by_volume = sorted(range(len(sizes)), key=lambda i: -int(np.prod(sizes[i])))
    by_side = sorted(range(len(sizes)), key=lambda i: (-int(np.max(sizes[i])), -int(np.prod(sizes[i]))))
    best = None
    for order in (by_volume, by_side):
        for axes in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            r = _greedy(sizes, order, axes)
            if r is not None and (best is None or int(np.prod(r[1])) < int(np.prod(best[1]))):
                best = r
    if best is None:
        raise BakeError(f"light volumes do not fit in a {MAX_AXIS}^3 atlas; lower their resolution")
    return best


def _pack_shelves(sizes: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
    total = float(sum(int(np.prod(s)) for s in sizes))
    widest = max(int(s[0]) for s in sizes)
    deepest = max(int(s[2]) for s in sizes)
    side = total ** (1.0 / 3.0)
    best = None
    for f in (1.0, 1.1, 1.25, 1.5, 2.0, 3.0):
        width = min(MAX_AXIS, max(widest, int(np.ceil(side * f))))
        depth = min(MAX_AXIS, max(deepest, int(np.ceil(side * f))))
        r = _shelves(sizes, width, depth)
        if r is not None and (best is None or int(np.prod(r[1])) < int(np.prod(best[1]))):
            best = r
    if best is None:
        raise BakeError(f"light volumes do not fit in a {MAX_AXIS}^3 atlas; lower their resolution")
    return best


@dataclass
class Atlas:
    image: np.ndarray  # (D, H, W, 4) float32 (values as stored, i.e. half-rounded)
    entries: list[list[tuple[np.ndarray, np.ndarray]]]  # per volume, per texture: (uvwMin, uvwScale)
    clamped: list[str]  # volumes whose values were clamped to the half-float range
    island_voxels: int = 0  # texels of the stored (padded) islands
    dering: list[str] = field(default_factory=list)  # per volume: "none" or "vrc" (store.pack.build sets it)

    @property
    def fill_ratio(self) -> float:
        """Island texels / atlas texels (1 = no empty space)."""
        return self.island_voxels / max(1, int(np.prod(self.image.shape[:3])))


def _edge(n: int) -> np.ndarray:
    """Indices -1..n into an axis of n, clamped: edge padding of one voxel each side."""
    return np.clip(np.arange(-1, n + 1), 0, n - 1)


def build(volumes: list[tuple[str, tuple[int, int, int], np.ndarray, np.ndarray]]) -> Atlas:
    """volumes: (prim path, resolution, L0 (N,3), L1 (N,3,3)) with flat x-fastest voxels."""
    islands: list[np.ndarray] = []
    index: dict[bytes, int] = {}
    refs: list[list[int]] = []
    clamped: list[str] = []
    for path, res, L0, L1 in volumes:
        rx, ry, rz = res
        tex = np.stack(textures(L0, L1))  # (3, N, 4)
        if np.any(np.abs(tex) > HALF_MAX):
            clamped.append(path)
            log.warning(
                f"{path}: values beyond the half-float range ({HALF_MAX:g}) clamped in the atlas; "
                "the .vdb keeps them exact"
            )
        half = np.clip(np.nan_to_num(tex, nan=0.0), -HALF_MAX, HALF_MAX).astype(np.float16).reshape(3, rz, ry, rx, 4)
        padded = half[:, _edge(rz)][:, :, _edge(ry)][:, :, :, _edge(rx)]  # one voxel of edge padding
        r = []
        for grid in padded:
            key = hashlib.sha1(grid.tobytes() + str(grid.shape).encode()).digest()
            if key not in index:
                index[key] = len(islands)
                islands.append(grid)
            r.append(index[key])
        refs.append(r)
    sizes = [np.array([g.shape[2], g.shape[1], g.shape[0]]) for g in islands]
    positions, extent = pack(sizes)
    W, H, D = (int(e) for e in extent)
    image = np.zeros((D, H, W, 4), np.float16)
    for g, p in zip(islands, positions):
        x, y, z = (int(v) for v in p)
        image[z : z + g.shape[0], y : y + g.shape[1], x : x + g.shape[2]] = g
    size = np.array([W, H, D], np.float64)
    entries = []
    for (_, res, _, _), r in zip(volumes, refs):
        e = []
        for isl in r:
            e.append(((positions[isl] + 1) / size, np.array(res, np.float64) / size))
        entries.append(e)
    return Atlas(image.astype(np.float32), entries, clamped, int(sum(g[..., 0].size for g in islands)))


def write(path: str, atlas: Atlas) -> None:
    D, H, W, _ = atlas.image.shape
    spec = oiio.ImageSpec(W, H * D, 4, oiio.HALF)
    spec.channelnames = ("R", "G", "B", "A")
    spec.attribute("compression", "zip")
    spec.attribute("usdlightvol:atlasSize", oiio.TypeDesc("int[3]"), (W, H, D))
    spec.attribute("usdlightvol:layout", LAYOUT)
    out = oiio.ImageOutput.create(path)
    if out is None or not out.open(path, spec):
        raise BakeError(f"{path}: cannot write atlas: {oiio.geterror()}")
    try:
        if not out.write_image(atlas.image.reshape(D * H, W, 4).astype(np.float16)):
            raise BakeError(f"{path}: cannot write atlas: {out.geterror()}")
    finally:
        out.close()


def read(path: str) -> np.ndarray:
    """(D, H, W, 4) float32 atlas from an EXR written by `write`."""
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise BakeError(f"{path}: cannot read atlas: {oiio.geterror()}")
    try:
        spec = inp.spec()
        size = spec.getattribute("usdlightvol:atlasSize")
        if size is None:
            raise BakeError(f"{path}: not a usdlightvol atlas (no usdlightvol:atlasSize in its header)")
        W, H, D = (int(v) for v in size)
        pixels = np.asarray(inp.read_image(0, 0, 0, 4, oiio.FLOAT), np.float32)
    finally:
        inp.close()
    return pixels.reshape(D, H, W, 4)
