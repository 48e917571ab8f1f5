"""Surface response at hit points: albedo, emission (nits) and opacity of batches of hits.

A material's inputs are small expression trees (materials.py builds them from shade networks):
constants, texture lookups at the hit's texture coordinate (UsdUVTexture / MaterialX image
nodes, through UsdTransform2d), and the arithmetic nodes between them.  Constant subtrees are
folded when built, so a material without textures is a constant.

`SurfaceSet` holds, per scene triangle, its material (-1: the constant per-triangle arrays of
the Scene) and its per-corner texture coordinates (T, 3, 2), and answers lookups for hits
given as (triangle, barycentrics b1, b2) with the point p = (1 - b1 - b2) v0 + b1 v1 + b2 v2
(Embree's u, v).  Textures are filtered at the scale of the bake's smallest voxel (not the ray
footprint): the mip level is log2 of that length measured in texels on the triangle (its
texture-space area over its world area), so a lookup averages what a probe can resolve.

Opacity (UsdPreviewSurface opacity / opacityThreshold, MaterialX opacity, OpenPBR
geometry_opacity): with a threshold > 0 a hit is cut out (rays pass) where opacity <
threshold and opaque elsewhere; without one, a ray passes with probability 1 - opacity
(stochastic transmission, unbiased).  trace.Tracer applies it to every ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.scene.textures import TextureFile

CHUNK = 1 << 18  # triangles per block when deriving per-triangle data
DENSITY_PERCENTILE = 5  # textures are kept from the level this percentile of triangles needs


class Ctx:
    """One batch of hits: triangles, barycentrics, and lazily their texture coordinates."""

    def __init__(self, surface: SurfaceSet, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray):
        self.surface, self.tri, self.b1, self.b2 = surface, tri, b1, b2
        self._st: tuple[np.ndarray, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.tri)

    def st(self) -> tuple[np.ndarray, np.ndarray]:
        """((N, 2) interpolated texture coordinates, (N,) filter width in uv units)."""
        if self._st is None:
            c = self.surface.st[self.tri].astype(np.float64)
            b1, b2 = self.b1[:, None], self.b2[:, None]
            st = c[:, 0] * (1.0 - b1 - b2) + c[:, 1] * b1 + c[:, 2] * b2
            self._st = (st, self.surface.footprint * self.surface.uv_density[self.tri])
        return self._st


class Expr:
    """A material input: eval(ctx) -> (N, C) float64; mean() -> (C,) its value with every
    texture replaced by its image mean (the per-triangle constant used where no lookup is made)."""

    constant = False

    def children(self) -> list[Expr]:
        """The expressions this one is made of (none for a leaf)."""
        return []

    def textures(self) -> list[Texture]:
        """The texture lookups in this tree."""
        out: list[Texture] = [self] if isinstance(self, Texture) else []
        for child in self.children():
            out += child.textures()
        return out

    def eval(self, ctx: Ctx) -> np.ndarray:
        raise NotImplementedError

    def mean(self) -> np.ndarray:
        raise NotImplementedError


@dataclass
class Const(Expr):
    value: np.ndarray
    constant = True

    def __post_init__(self):
        self.value = np.asarray(self.value, np.float64).reshape(-1)

    def eval(self, ctx):
        return np.broadcast_to(self.value, (len(ctx), len(self.value)))

    def mean(self):
        return self.value


class Coord:
    """Texture coordinates: eval(ctx) -> ((N, 2) uv, (N,) filter width in uv units);
    width_scale: the factor it applies to the primvar's filter width (0: a constant)."""

    @property
    def width_scale(self) -> float:
        return 1.0

    def eval(self, ctx: Ctx):
        raise NotImplementedError


@dataclass
class PrimvarCoord(Coord):
    """The scene's per-corner texture coordinates (the primvar `name`, see SurfaceSet)."""

    name: str = "st"

    def eval(self, ctx):
        return ctx.st()


@dataclass
class ConstCoord(Coord):
    value: tuple[float, float] = (0.0, 0.0)

    @property
    def width_scale(self) -> float:
        return 0.0

    def eval(self, ctx):
        return np.broadcast_to(np.asarray(self.value, np.float64), (len(ctx), 2)), np.zeros(len(ctx))


@dataclass
class Transform2d(Coord):
    """UsdTransform2d: out = R(rotation degrees) (scale * in) + translation."""

    inner: Coord
    rotation: float = 0.0
    scale: tuple[float, float] = (1.0, 1.0)
    translation: tuple[float, float] = (0.0, 0.0)

    @property
    def width_scale(self) -> float:
        return self.inner.width_scale * float(np.max(np.abs(self.scale)))

    def eval(self, ctx):
        uv, width = self.inner.eval(ctx)
        s = np.asarray(self.scale, np.float64)
        a = np.radians(self.rotation)
        c, si = np.cos(a), np.sin(a)
        x, y = uv[:, 0] * s[0], uv[:, 1] * s[1]
        out = np.stack([c * x - si * y, si * x + c * y], axis=1) + np.asarray(self.translation, np.float64)
        return out, width * float(np.max(np.abs(s)))


@dataclass
class Texture(Expr):
    """texture(coord) * scale + bias (RGBA), then the channels `pick` (indices into RGBA)."""

    file: TextureFile
    coord: Coord
    wrap_s: str = "useMetadata"
    wrap_t: str = "useMetadata"
    scale: np.ndarray = field(default_factory=lambda: np.ones(4))
    bias: np.ndarray = field(default_factory=lambda: np.zeros(4))
    pick: tuple[int, ...] = (0, 1, 2)

    def eval(self, ctx):
        uv, width = self.coord.eval(ctx)
        rgba = self.file.sample(uv, self.wrap_s, self.wrap_t, width) * self.scale + self.bias
        return rgba[:, list(self.pick)]

    def mean(self):
        return (self.file.mean * self.scale + self.bias)[list(self.pick)]


@dataclass
class Op(Expr):
    """A node on its inputs' values (broadcast one channel to many): multiply, add, mix
    (fg * m + bg * (1 - m)), extract (channel `index` of the first input)."""

    kind: str
    args: list[Expr]
    index: int = 0

    def children(self) -> list[Expr]:
        return list(self.args)

    def eval(self, ctx):
        return self._apply([a.eval(ctx) for a in self.args])

    def mean(self):
        return self._apply([np.asarray(a.mean())[None] for a in self.args])[0]

    def _apply(self, v: list[np.ndarray]) -> np.ndarray:
        if self.kind == "extract":
            return v[0][:, min(max(self.index, 0), v[0].shape[1] - 1)][:, None]
        if self.kind == "multiply":
            return _fit(v[0], v[1]) * _fit(v[1], v[0])
        if self.kind == "add":
            return _fit(v[0], v[1]) + _fit(v[1], v[0])
        fg, bg, m = v
        return _fit(fg, bg) * _fit(m, fg) + _fit(bg, fg) * (1.0 - _fit(m, bg))


def _fit(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a with as many channels as max(a, b) has (a single channel repeated; more truncated/tiled)."""
    n = max(a.shape[1], b.shape[1])
    if a.shape[1] == n:
        return a
    if a.shape[1] == 1:
        return np.repeat(a, n, axis=1)
    return np.resize(a.T, (n, a.shape[0])).T


def op(kind: str, args: list[Expr], index: int = 0) -> Expr:
    """Op, folded to a Const when every input is constant."""
    e = Op(kind, list(args), index)
    return Const(e.mean()) if all(a.constant for a in args) else e


def resize(e: Expr, n: int) -> Expr:
    """e with n channels (np.resize semantics)."""
    if e.constant:
        return Const(np.resize(e.mean(), n))
    k = len(np.asarray(e.mean()))
    if k == n:
        return e
    if k == 1:
        return Op("multiply", [e, Const(np.ones(n))])
    return _Channels(e, tuple(int(i) for i in np.resize(np.arange(k), n)))


@dataclass
class _Channels(Expr):
    inner: Expr
    pick: tuple[int, ...]

    def children(self) -> list[Expr]:
        return [self.inner]

    def eval(self, ctx):
        return self.inner.eval(ctx)[:, list(self.pick)]

    def mean(self):
        return np.asarray(self.inner.mean())[list(self.pick)]


@dataclass
class Material:
    """Per-hit inputs of one material: albedo (3), emission (3, nits), opacity (1 channel or
    the mean of 3) and the cut-out threshold (0: stochastic transmission)."""

    albedo: Expr
    emission: Expr
    opacity: Expr
    threshold: float = 0.0

    @property
    def textured(self) -> bool:
        return not (self.albedo.constant and self.emission.constant)

    @property
    def needs_st(self) -> bool:
        return self.textured or not self.opacity.constant

    @property
    def opaque(self) -> bool:
        """No ray ever passes: constant opacity 1 (or at or above the threshold)."""
        if not self.opacity.constant:
            return False
        o = float(np.mean(self.opacity.mean()))
        return o >= self.threshold if self.threshold > 0 else o >= 1.0


def albedo_of(e: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(e), 0.0, 1.0)


def emission_of(e: np.ndarray) -> np.ndarray:
    return np.maximum(np.nan_to_num(e, posinf=0.0), 0.0)


class SurfaceSet:
    """Materials of a scene's triangles.  material: (T,) index into materials (-1: constant,
    answered from the Scene's per-triangle arrays); st: (T, 3, 2) per-corner texture
    coordinates; uv_density: (T,) texture-space length per world length (sqrt of the area
    ratio); footprint: the filter width in world units (the smallest voxel)."""

    def __init__(
        self,
        materials: list[Material],
        material: np.ndarray,
        st: np.ndarray,
        vertices: np.ndarray,
        triangles: np.ndarray,
        footprint: float,
    ):
        self.materials = materials
        self.material = np.asarray(material, np.int32)
        self.st = np.asarray(st, np.float32).reshape(-1, 3, 2)
        self.footprint = float(footprint)
        self.uv_density = np.zeros(len(self.material), np.float32)
        for k in range(0, len(self.material), CHUNK):  # in chunks: no scene-sized temporaries
            sl = slice(k, k + CHUNK)
            v = vertices[triangles[sl]]
            world = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
            s = self.st[sl].astype(np.float64)
            e1, e2 = s[:, 1] - s[:, 0], s[:, 2] - s[:, 0]
            uv = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                self.uv_density[sl] = np.nan_to_num(np.sqrt(uv / world), nan=0.0, posinf=0.0)
        ids = np.arange(len(materials))
        textured = np.array([m.textured for m in materials] + [False], bool)
        clear = np.array([not m.opaque for m in materials] + [False], bool)
        self.textured_tri = textured[np.where(self.material >= 0, self.material, len(ids))]
        self.clear = clear[np.where(self.material >= 0, self.material, len(ids))]  # (T,) rays may pass
        self._prepare()

    def _prepare(self) -> None:
        """Read each texture's mip levels from the filter width of the 5th percentile of its
        triangles' texture density down (the few triangles with sparser texture coordinates,
        stretched or degenerate ones, read the finest level kept: slightly blurrier)."""
        widths: dict[int, tuple[TextureFile, float]] = {}
        for i, mat in enumerate(self.materials):
            dens = self.uv_density[self.material == i]
            dens = dens[dens > 0]
            if not len(dens):
                continue
            w = self.footprint * float(np.percentile(dens, DENSITY_PERCENTILE))
            for tex in mat.albedo.textures() + mat.emission.textures() + mat.opacity.textures():
                wi = w * tex.coord.width_scale
                prev = widths.get(id(tex.file), (tex.file, np.inf))[1]
                widths[id(tex.file)] = (tex.file, min(prev, wi))
        for file, w in widths.values():
            file.prepare(w)

    @property
    def any_textured(self) -> bool:
        return bool(self.textured_tri.any())

    @property
    def any_clear(self) -> bool:
        return bool(self.clear.any())

    def _each(self, tri, b1, b2, mask, get):
        """(index into the batch, that sub-batch's Ctx, Material) for each material among the
        hits where mask[tri]."""
        sel = np.nonzero(mask[tri])[0]
        if not len(sel):
            return
        mats = self.material[tri[sel]]
        for m in np.unique(mats):
            idx = sel[mats == m]
            yield idx, get(self.materials[m]).eval(Ctx(self, tri[idx], b1[idx], b2[idx]))

    def albedo(self, base: np.ndarray, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """(N, 3) albedo at the hits; base: the scene's per-triangle albedo (T, 3)."""
        out = base[tri]
        for idx, v in self._each(tri, b1, b2, self.textured_tri, lambda m: m.albedo):
            out[idx] = albedo_of(v)
        return out

    def emission(self, base: np.ndarray, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """(N, 3) emitted radiance (nits) at the hits; base: the scene's per-triangle emission."""
        out = base[tri]
        for idx, v in self._each(tri, b1, b2, self.textured_tri, lambda m: m.emission):
            out[idx] = emission_of(v)
        return out

    def passes(self, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(N,) bool: a ray passes through the hit (cut out below the threshold, or transmitted
        when u (N,) in [0, 1) is at least the opacity)."""
        out = np.zeros(len(tri), bool)
        sel = np.nonzero(self.clear[tri])[0]
        if not len(sel):
            return out
        mats = self.material[tri[sel]]
        for m in np.unique(mats):
            idx = sel[mats == m]
            mat = self.materials[m]
            o = mat.opacity.eval(Ctx(self, tri[idx], b1[idx], b2[idx]))
            o = np.nan_to_num(o.mean(axis=1) if o.shape[1] > 1 else o[:, 0])
            out[idx] = o < mat.threshold if mat.threshold > 0 else u[idx] >= o
        return out
