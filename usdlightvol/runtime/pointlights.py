"""Point Light Volumes: UsdLux lights evaluated analytically at run time as L1 SH.

A SphereLight (point, or spot with ShapingAPI), RectLight or DiskLight with the applied schema
`PointLightVolumeAPI` is left out of the volume bake and packed into a few float32 numbers
(`PackedLight`, authored as `pointLightVolume:packed:*`) that a shader evaluates per pixel, in
the one convention of usdlightvol:

    E(n) / pi  ~=  L0 + dot(L1, n)          per colour channel, L1 in world axes

Units: lengths in stage units; `colour` is the emitted radiance L (nits, normalize applied), so
L0 and L1 are radiance like the baked volumes' and add to them.

The runtime model, all types: L1 is exact, the source's irradiance vector / 2pi
(L1 = (1/2pi) int L(w) w dw), and L0 = |L1| per channel instead of the mean radiance.  The
plain L1 projection of a small source reads only 3/4 of the irradiance facing it and goes
negative facing away (down to -L0).  With L0 = |L1|, L0 + dot(L1, n) = |Phi| (1 + cos a) / 2pi:
exact facing the source whenever it lies wholly above that normal's horizon (a sphere: at every
distance), 0 facing straight away, never negative, and half the facing value side-on.  This is
the reference system's point-light shape (L0 = att, L1 = att l) at the physical scale; its seed
att = I s^2 / (d^2 + s^2) with I = L would read 2x.  For any convex planar emitter seen from its
lit side |L1| >= L omega / 4pi (the true mean radiance), so L0 never under-reads it.

- point / spot (sphere of radius s at distance d, sin^2 t = s^2 / d^2): L0 = L s^2 / (2 d^2),
  L1 = L0 l (l: unit vector to the centre).  Inside the sphere (d < s) continued as L0 = L/2,
  L1 = (L/2)(d/s) l: continuous at d = s and 0 at the centre (physically a receiver inside gets
  nothing, the surface emits outward; the runtime keeps it finite and smooth).  Spot: times the
  UsdLux cone factor (1 - smoothstep in angle from cone * (1 - softness) to cone) of the
  direction centre -> receiver; inside the sphere that cosine is dot(p - c, axis) / s, so it too
  is continuous at the centre.  0 outside the cone.
- rect: exact irradiance vector of the rectangle by Lambert's formula (edge angle times unit
  edge normal, each edge's term as an atan difference); a sheared RectLight (a parallelogram)
  through the general polygon form.  One-sided: 0 behind the emitting (local -Z) side.
- disk: exact closed-form irradiance vector of a circular disk (axial and radial components of
  the point-to-disk vector form factor, rearranged to avoid cancellation); a non-uniformly
  scaled disk (an ellipse) is evaluated as the circle of the same area.  One-sided.

Range and window: authored `pointLightVolume:range` (stage units) is used as is; otherwise R
is where the far-field E/pi facing the light on its axis, brightest channel, falls to the
brightness cutoff c (`pointLightVolume:brightnessCutoff`, fallback 0.35, in the units of
L0 + dot(L1, n)):

    R^2 = max(rgb) L A / (pi c)       A = projected area: pi s^2, 4 |u x v|, pi r^2

(a sphere: R = s sqrt(max(rgb) L / c)).  Values are multiplied by a window that is exactly 1
for d <= R/2 and falls to 0 at R, w = smoothstep(saturate((1 - d^2 / R^2) * 4/3)): physical over
most of the range (the seed's saturate(1 - d^2/R^2)^2 is already 0.56 at R/2), C1-continuous,
and exactly 0 beyond R (d measured from the light's centre).

Baked shadows: with `pointLightVolume:bakedShadows` the bake stores, per volume the light
reaches, the visible fraction of its emitter per voxel (shadowmask.py) in the channel
`pointLightVolume:packed:shadowSlot` (0-3, slots.py; -1 unshadowed) of the volume's mask
texture, and the runtime multiplies the light's L0 and L1 by it (evaluate_lights(shadow=...)).

Not packed: ShapingAPI focus / focusTint and shaping on rect or disk lights (warnings),
light-link collections (a runtime light reaches everything in range).
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux
from scipy.linalg import blas as _blas

from usdlightvol.errors import BakeError
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.lights.usdlux import base_radiance
from usdlightvol.lights.usdlux import read_light as read_usdlux_light
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import gf_to_numpy

log = logging.getLogger("usdlightvol")

KINDS = ("point", "spot", "rect", "disk")
DEFAULT_CUTOFF = 0.35  # pointLightVolume:brightnessCutoff fallback (E/pi units)
POINT_RADIUS_METERS = 0.01  # source radius given to a radius-0 SphereLight (1 cm)

PACKED = "pointLightVolume:packed:"
ATTR_KIND = PACKED + "kind"
ATTR_POSITION = PACKED + "position"
ATTR_COLOR = PACKED + "color"
ATTR_RANGE_SQUARED = PACKED + "rangeSquared"
ATTR_DIRECTION = PACKED + "direction"
ATTR_COS_CONE = PACKED + "cosConeAngle"
ATTR_COS_SMOOTH = PACKED + "cosSmoothStart"
ATTR_SIZE = PACKED + "size"
ATTR_AXIS_U = PACKED + "axisU"
ATTR_AXIS_V = PACKED + "axisV"
ATTR_SHADOW_SLOT = PACKED + "shadowSlot"  # baked-shadow mask channel 0-3, -1 none (slots.py)
BAKED_SHADOWS = schema.PLV_BAKED_SHADOWS  # input: bake a shadow mask for this light
MAX_RANGE_SQUARED = float(np.finfo(np.float32).max)  # ranges are capped where R^2 still fits a float32


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class PackedLight:
    """The runtime data of one light (world space, stage units, float32-representable).

    kind       'point' | 'spot' | 'rect' | 'disk'
    position   (3,) sphere centre / rect or disk centre
    colour     (3,) emitted radiance L (nits, normalize applied).  For a sphere of radius s the
               far-field E/pi facing it is colour * s^2 / d^2.
    range      cull range R (stage units); the runtime stores R^2
    direction  (3,) unit emission axis: the spot's cone axis (local -Z), the rect/disk's
               emitting normal (local -Z side); point: local -Z (unused)
    cos_cone, cos_smooth   spot: cos of the cone angle and of the smooth-start angle
               cone * (1 - softness); other kinds -1, -1 (no cone)
    size       point/spot: source radius s; disk: radius of the equal-area circle; rect: 0
    axis_u, axis_v   rect: half-width / half-height vectors (local X, Y); disk: radius vectors
               (local X, Y); point/spot: zero
    """

    kind: str
    position: np.ndarray
    colour: np.ndarray
    range: float
    direction: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    cos_cone: float = -1.0
    cos_smooth: float = -1.0
    size: float = 0.0
    axis_u: np.ndarray = field(default_factory=_zeros3)
    axis_v: np.ndarray = field(default_factory=_zeros3)
    path: str = ""
    baked_shadows: bool = False  # pointLightVolume:bakedShadows (input)
    shadow_slot: int = -1  # mask channel 0-3 in every volume it reaches; -1: unshadowed

    def quantised(self) -> PackedLight:
        """The same light with every value rounded to float32 (range via float32 R^2, R^2 capped
        at MAX_RANGE_SQUARED, the largest float32, so R <= 1.8e19 stage units)."""
        f = lambda v: np.asarray(v, dtype=np.float32).astype(np.float64)  # noqa: E731
        r2 = float(np.float32(min(self.range * self.range, MAX_RANGE_SQUARED)))  # capped: no float32 overflow
        return PackedLight(
            self.kind,
            f(self.position),
            f(self.colour),
            float(np.sqrt(r2)),
            f(self.direction),
            float(f(self.cos_cone)),
            float(f(self.cos_smooth)),
            float(f(self.size)),
            f(self.axis_u),
            f(self.axis_v),
            self.path,
            self.baked_shadows,
            self.shadow_slot,
        )


# ---------------------------------------------------------------------------------------------
# Reading UsdLux lights


def _finite_array(path: str, what: str, value: object) -> np.ndarray:
    """value as float64; BakeError naming the attribute unless every entry is finite."""
    arr = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise BakeError(f"{path}: {what} is not finite ({arr.tolist()})")
    return arr


def _finite(path: str, what: str, value: object) -> float:
    """A finite number; BakeError naming the attribute otherwise."""
    return float(_finite_array(path, what, value))


def _get(prim: Usd.Prim, name: str, time):
    attr = prim.GetAttribute(name)
    return attr.Get(time) if attr and attr.HasAuthoredValue() else None


def _unit(path: str, v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 0:
        raise BakeError(f"{path}: {what} is degenerate (zero scale in the light's transform)")
    return v / n


def read_light(prim: Usd.Prim, xf_cache: UsdGeom.XformCache, time=Usd.TimeCode.Default()) -> PackedLight:
    """Pack one light prim with PointLightVolumeAPI (SphereLight, RectLight or DiskLight).

    The light is read by the bake's own UsdLux reader (lights.read_light: radius, normalize,
    shaping, transform), then packed.  BakeError naming the prim for a missing schema, an
    unsupported type, a non-finite or negative emission, a degenerate transform or size, or
    an invalid range / cutoff."""
    path = str(prim.GetPath())
    if not schema.has_point_light_volume_api(prim):
        raise BakeError(f"{path}: {schema.POINT_LIGHT_VOLUME_API} is not applied")
    if not (prim.IsA(UsdLux.SphereLight) or prim.IsA(UsdLux.RectLight) or prim.IsA(UsdLux.DiskLight)):
        raise BakeError(
            f"{path}: {schema.POINT_LIGHT_VOLUME_API} supports SphereLight, RectLight and DiskLight, "
            f"not {prim.GetTypeName() or 'a typeless prim'}"
        )
    m = gf_to_numpy(xf_cache.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(m)):
        raise BakeError(f"{path}: light transform is not finite")
    ax = m[:3, :3]
    if np.any(base_radiance(prim, time) < 0):
        raise BakeError(f"{path}: negative light emission ({base_radiance(prim, time).tolist()}) cannot be packed")
    _unit(path, -ax[2], "local -Z axis")
    _check_sizes(prim, path, time)
    light = read_usdlux_light(prim, xf_cache, time, None)
    if light is None:
        raise BakeError(f"{path}: {prim.GetTypeName()} has zero area")
    if isinstance(light, (PointLight, SphereLight)):
        packed, area = _pack_sphere(prim, path, light, ax)
    else:
        packed, area = _pack_planar(prim, path, light)
    packed.range = _range(prim, path, time, packed.colour, area)
    packed.baked_shadows = bool(_get(prim, BAKED_SHADOWS, time) or False)
    return packed.quantised()


def _check_sizes(prim, path, time) -> None:
    """Sizes the packer refuses: non-finite or negative radius, width, height."""
    for name in ("radius", "width", "height"):
        attr = prim.GetAttribute("inputs:" + name)
        if not attr:
            continue
        value = _finite(path, name, attr.Get(time))
        if value < 0:
            what = "width and height" if name in ("width", "height") else name
            raise BakeError(f"{path}: {what} must be >= 0, got {value}")


def _pack_sphere(prim, path, light, ax):
    """A point (PointLight: radiant intensity I) or sphere (SphereLight: radiance L) light."""
    if isinstance(light, PointLight):
        # the baker's point of radiant intensity I spread over a sphere of radius s:
        # colour = I / (pi s^2) has the same far field
        r = light.min_distance
        s = r if r > 0 else POINT_RADIUS_METERS / float(UsdGeom.GetStageMetersPerUnit(prim.GetStage()))
        colour = light.radiance / (np.pi * s * s)
        centre = light.position
    else:
        s, colour, centre = light.radius, light.radiance, light.centre
    axis = _unit(path, -ax[2], "local -Z axis")
    kind, cos_cone, cos_smooth = "point", -1.0, -1.0
    sh = light.shaping
    if sh is not None:
        cone = _finite(path, "shaping:cone:angle", sh.cone_angle)
        softness = _finite(path, "shaping:cone:softness", sh.softness)
        if cone < 0:
            raise BakeError(f"{path}: shaping:cone:angle must be >= 0, got {cone}")
        if sh.focus > 0:
            log.warning(f"{path}: shaping:focus is not part of the packed point light; ignored")
        if cone < 180.0:
            cut = np.radians(cone)
            start = cut * (1.0 - float(np.clip(softness, 0.0, 1.0)))
            kind, cos_cone, cos_smooth = "spot", float(np.cos(cut)), float(np.cos(start))
    packed = PackedLight(kind, centre.copy(), colour, 0.0, axis, cos_cone, cos_smooth, s, path=path)
    return packed, np.pi * s * s


def _pack_planar(prim, path, light):
    """A rect or disk (AreaLight: radiance L, half-axes ex, ey, emitting normal)."""
    if light.shaping is not None and light.shaping.cone_angle < 180.0:
        log.warning(f"{path}: ShapingAPI on a {prim.GetTypeName()} is not packed; emitted as unshaped")
    u, v, area = light.ex.copy(), light.ey.copy(), float(light.area)
    if not area > 0:
        raise BakeError(f"{path}: {prim.GetTypeName()} has zero area")
    kind, size = ("rect", 0.0) if light.shape == "rect" else ("disk", float(np.sqrt(area / np.pi)))
    normal = _unit(path, light.normal, "emitting normal")  # emits along local -Z
    packed = PackedLight(
        kind, light.centre.copy(), light.radiance.copy(), 0.0, normal, -1.0, -1.0, size, u, v, path=path
    )
    return packed, area


def _range(prim, path, time, colour, area) -> float:
    authored = _get(prim, schema.PLV_RANGE, time)
    if authored is not None:
        rng = _finite(path, schema.PLV_RANGE, authored)
        if rng < 0:
            raise BakeError(f"{path}: {schema.PLV_RANGE} must be >= 0, got {rng}")
        return rng
    cutoff = _get(prim, schema.PLV_CUTOFF, time)
    cutoff = _finite(path, schema.PLV_CUTOFF, DEFAULT_CUTOFF if cutoff is None else cutoff)
    if not cutoff > 0:
        raise BakeError(f"{path}: {schema.PLV_CUTOFF} must be > 0, got {cutoff}")
    r2 = float(np.max(colour)) * area / (np.pi * cutoff)
    if not np.isfinite(r2):
        raise BakeError(f"{path}: range from the brightness cutoff is not finite")
    return float(np.sqrt(r2))


# ---------------------------------------------------------------------------------------------
# Authoring and reading back the packed data


def _packed_values(p: PackedLight) -> dict:
    T = Sdf.ValueTypeNames
    vec = lambda v: tuple(float(x) for x in v)  # noqa: E731
    return {
        ATTR_KIND: (T.Token, p.kind),
        ATTR_POSITION: (T.Float3, vec(p.position)),
        ATTR_COLOR: (T.Color3f, vec(p.colour)),
        ATTR_RANGE_SQUARED: (T.Float, float(p.range) ** 2),
        ATTR_DIRECTION: (T.Float3, vec(p.direction)),
        ATTR_COS_CONE: (T.Float, float(p.cos_cone)),
        ATTR_COS_SMOOTH: (T.Float, float(p.cos_smooth)),
        ATTR_SIZE: (T.Float, float(p.size)),
        ATTR_AXIS_U: (T.Float3, vec(p.axis_u)),
        ATTR_AXIS_V: (T.Float3, vec(p.axis_v)),
        ATTR_SHADOW_SLOT: (T.Int, int(p.shadow_slot)),
    }


def author(layer: Sdf.Layer, packed: PackedLight, path: str) -> None:
    """Author `pointLightVolume:packed:*` on the prim spec at `path` in `layer` (an over when
    the layer has no spec there).  Float32 values, world space, stage units."""
    with Sdf.ChangeBlock():
        spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(path))
        for name, (type_name, value) in _packed_values(packed).items():
            attr = spec.attributes.get(name)
            if attr is None:
                variability = Sdf.VariabilityUniform if name == ATTR_KIND else Sdf.VariabilityVarying
                attr = Sdf.AttributeSpec(spec, name, type_name, variability, False)  # schema outputs
            if type_name in (Sdf.ValueTypeNames.Float3, Sdf.ValueTypeNames.Color3f):
                value = Gf.Vec3f(*value)
            attr.default = value


def clear_stale(layer: Sdf.Layer, keep: set[str]) -> None:
    """Remove `pointLightVolume:packed:*` opinions from prim specs in layer whose light is no
    longer packed (hidden, API removed, deleted), so an earlier bake's data does not linger."""
    stale: list[Sdf.Path] = []

    def visit(path: Sdf.Path) -> None:  # every spec of the layer: only names are looked at here
        if path.IsPrimPropertyPath() and path.name.startswith(PACKED) and str(path.GetPrimPath()) not in keep:
            stale.append(path)

    layer.Traverse(Sdf.Path.absoluteRootPath, visit)
    for path in stale:
        spec = layer.GetPrimAtPath(path.GetPrimPath())
        spec.RemoveProperty(spec.attributes[path.name])


def read_authored(prim: Usd.Prim, time=Usd.TimeCode.Default()) -> PackedLight:
    """Rebuild a PackedLight from the authored `pointLightVolume:packed:*` attributes only."""
    path = str(prim.GetPath())

    def get(name):
        attr = prim.GetAttribute(name)
        value = attr.Get(time) if attr else None
        if value is None:
            raise BakeError(f"{path}: {name} is not authored (run the point-light packing first)")
        return value

    kind = str(get(ATTR_KIND))
    if kind not in KINDS:
        raise BakeError(f"{path}: {ATTR_KIND} must be one of {', '.join(KINDS)}, got {kind!r}")
    vec = lambda name: _finite_array(path, name, np.array(get(name), dtype=np.float64))  # noqa: E731
    scalar = lambda name: float(_finite(path, name, get(name)))  # noqa: E731
    r2 = scalar(ATTR_RANGE_SQUARED)
    if r2 < 0:
        raise BakeError(f"{path}: {ATTR_RANGE_SQUARED} must be >= 0, got {r2}")
    slot_attr = prim.GetAttribute(ATTR_SHADOW_SLOT)
    slot = slot_attr.Get(time) if slot_attr and slot_attr.HasAuthoredValue() else -1
    if not isinstance(slot, int) or not -1 <= slot <= 3:
        raise BakeError(f"{path}: {ATTR_SHADOW_SLOT} must be an int from -1 to 3, got {slot!r}")
    return PackedLight(
        kind,
        vec(ATTR_POSITION),
        vec(ATTR_COLOR),
        float(np.sqrt(r2)),
        vec(ATTR_DIRECTION),
        scalar(ATTR_COS_CONE),
        scalar(ATTR_COS_SMOOTH),
        scalar(ATTR_SIZE),
        vec(ATTR_AXIS_U),
        vec(ATTR_AXIS_V),
        path=path,
        baked_shadows=slot >= 0,
        shadow_slot=slot,
    )


def pack_stage(stage: Usd.Stage, time=Usd.TimeCode.Default()) -> list[PackedLight]:
    """read_light for every active, visible light prim with PointLightVolumeAPI on the stage."""
    xf = UsdGeom.XformCache(time)
    return [
        read_light(prim, xf, time)
        for prim in stage.Traverse()
        if prim.HasAPI(UsdLux.LightAPI)
        and schema.has_point_light_volume_api(prim)
        and UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible
    ]


# ---------------------------------------------------------------------------------------------
# Evaluation
#
# Dense over (lights of one kind near a block of points) x (the block's points), structure of
# arrays: every quantity is an (M, C) array, light parameters are (M, 1) columns.  Points are
# put in Morton order first so that a block is spatially compact, and lights whose range misses
# the block's bounding box are dropped before any arithmetic.  The arithmetic runs in float32
# (what a GPU does) relative to a point of the block, so large world coordinates lose nothing;
# sums over lights go through BLAS and the totals are float64.

_PAIR_BUDGET = 1 << 15  # light x point pairs per block: temporaries stay in cache, and
# BLAS products stay below OpenBLAS's multi-threading sizes
_CHUNK = 8192  # points per task of the thread pool
_TINY_HEIGHT = 1e-12  # receivers closer than this (stage units) to a planar emitter's
# plane are evaluated at this height (the limit from the lit side)
_L0_MARGIN = 1.0 + 1e-5  # L0 = |L1| * this: float rounding never makes L0 + dot(L1, n) < 0


@dataclass
class _Group:
    """The lights of one evaluation model, as per-light arrays of length M."""

    model: str  # point | spot | rect | quad (sheared rect) | disk
    pos: np.ndarray  # (M, 3) float64
    colour: np.ndarray  # (M, 3)
    r2: np.ndarray  # (M,) range^2
    rows: dict  # name -> (M,) parameter
    frame: np.ndarray  # (M, 3, 3) rows: the axes the model's L1 comes in
    # (planar lights: t1, t2, emitting normal; spheres: world)
    index: np.ndarray  # (M,) position of each light in the caller's list


def _model_of(lt: PackedLight) -> str:
    if lt.kind != "rect":
        return lt.kind
    u, v = np.asarray(lt.axis_u), np.asarray(lt.axis_v)
    return "rect" if abs(u @ v) <= 1e-6 * np.linalg.norm(u) * np.linalg.norm(v) else "quad"


def _groups(lights: list[PackedLight]) -> list[_Group]:
    groups = []
    for model in ("point", "spot", "rect", "quad", "disk"):
        idx = [
            i
            for i, lt in enumerate(lights)
            if _model_of(lt) == model and lt.range > 0 and np.any(np.asarray(lt.colour) != 0)
        ]
        if not idx:
            continue
        ls = [lights[i] for i in idx]

        def arr(name: str, ls=ls) -> np.ndarray:
            return np.array([getattr(lt, name) for lt in ls], dtype=np.float64)

        pos, colour, r2 = arr("position"), arr("colour"), arr("range") ** 2
        normal = arr("direction")
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
        rows: dict = {"win": (4.0 / 3.0) / r2}
        frame = np.broadcast_to(np.eye(3), (len(ls), 3, 3))  # spheres: world axes
        if model in ("point", "spot"):
            rows["s2"] = np.maximum(arr("size"), 1e-30) ** 2
        if model == "spot":
            cut = np.arccos(np.clip(arr("cos_cone"), -1.0, 1.0))
            start = np.minimum(np.arccos(np.clip(arr("cos_smooth"), -1.0, 1.0)), cut)
            width = cut - start
            rows.update(
                ax=normal[:, 0],
                ay=normal[:, 1],
                az=normal[:, 2],
                start=start,
                inv_width=np.where(width > 0, 1.0 / np.maximum(width, 1e-30), 1e30),
            )
        if model in ("rect", "quad", "disk"):
            u, v = arr("axis_u"), arr("axis_v")
            t1 = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
            t2 = np.cross(normal, t1)  # t1 x t2 = normal
            frame = np.stack([t1, t2, normal], axis=1)
        if model == "rect":  # [-a, a] x [-b, b] in (t1, t2)
            rows.update(a=np.linalg.norm(u, axis=1), b=np.linalg.norm(v, axis=1))
            rows.update(a2=2.0 * rows["a"], b2=2.0 * rows["b"])
        if model == "quad":
            corners = np.stack([-u - v, u - v, u + v, -u + v], axis=1)  # (M, 4, 3)
            vx = np.einsum("mkj,mj->mk", corners, t1)
            vy = np.einsum("mkj,mj->mk", corners, t2)
            ex, ey = np.roll(vx, -1, 1) - vx, np.roll(vy, -1, 1) - vy
            cw = ex[:, 0] * ey[:, 1] - ey[:, 0] * ex[:, 1] < 0  # make them counter-clockwise
            vx[cw], vy[cw] = vx[cw][:, ::-1], vy[cw][:, ::-1]
            ex, ey = np.roll(vx, -1, 1) - vx, np.roll(vy, -1, 1) - vy
            for k in range(4):
                rows.update(
                    {
                        f"vx{k}": vx[:, k],
                        f"vy{k}": vy[:, k],
                        f"ex{k}": ex[:, k],
                        f"ey{k}": ey[:, k],
                        f"e2{k}": ex[:, k] ** 2 + ey[:, k] ** 2,
                    }
                )
        if model == "disk":
            rows.update(rd=arr("size"), rd2=arr("size") ** 2)
        groups.append(_Group(model, pos, colour, r2, rows, frame, np.array(idx, np.int64)))
    return groups


def _clamp01(x):
    return np.minimum(np.maximum(x, 0.0), 1.0)


def _sphere(b):
    """Unit-radiance (a0, a1) of a sphere: exact outside, continued inside it (L0 = 1/2,
    L1 = (1/2)(d/s) toward the centre); spot: times the UsdLux cone factor."""
    d, d2, r = b.d(), b.d2(), b.rows
    q = np.maximum(d2, r["s2"])
    a0 = 0.5 * r["s2"] / q
    rq = 1.0 / np.sqrt(q)
    k = -a0 * rq  # a1 = k (p - centre): toward the light
    if "start" in r:  # smoothstep in angle, as UsdLux
        c = (d[0] * r["ax"] + d[1] * r["ay"] + d[2] * r["az"]) * rq
        t = _clamp01((np.arccos(np.minimum(np.maximum(c, -1.0), 1.0)) - r["start"]) * r["inv_width"])
        m = 1.0 - t * t * (3.0 - 2.0 * t)
        a0 = a0 * m
        k = k * m
    return a0, (k * d[0], k * d[1], k * d[2])


def _lobe(fx, fy, fz):
    """(|L1|, L1): L0 = |L1| per unit radiance (components in any orthonormal frame)."""
    return np.sqrt(fx * fx + fy * fy + fz * fz), (fx, fy, fz)


def _rect(b):
    """Exact rectangle [-a, a] x [-b, b] (orthogonal axes).  Lambert's irradiance vector
    -1/2 sum_i theta_i unit(v_i x v_(i+1)) with each edge's theta_i unit(...) written as
    (atan(end / rho) - atan(start / rho)) / rho times an in-plane-free vector; one-sided."""
    x, y, h = b.local()
    r = b.rows
    lit = h > 0
    h = np.maximum(h, _TINY_HEIGHT)
    h2 = h * h
    xa, xb = -r["a"] - x, r["a"] - x  # vertex - point, local
    ya, yb = -r["b"] - y, r["b"] - y
    xx, yy = xa * xb, ya * yb

    def edge(offset, length, along):  # (atan(B/rho) - atan(A/rho)) / rho
        rho2 = offset * offset + h2
        rho = np.sqrt(rho2)
        return np.arctan2(rho * length, rho2 + along) / rho

    g0, g2 = edge(ya, r["a2"], xx), edge(yb, r["a2"], xx)  # edges along t1 at y = -b, +b
    g1, g3 = edge(xb, r["b2"], yy), edge(xa, r["b2"], yy)  # edges along t2 at x = +a, -a
    s = np.where(lit, 0.25 / np.pi, 0.0).astype(h.dtype)  # (1/2pi) x 1/2, one-sided
    sh = s * h
    return _lobe(sh * (g3 - g1), sh * (g0 - g2), s * (ya * g0 - yb * g2 - xb * g1 + xa * g3))


def _quad(b):
    """Exact parallelogram (a sheared RectLight): Lambert's formula over its 4 edges
    (vertices counter-clockwise about the emitting normal), one-sided."""
    x, y, h = b.local()
    r = b.rows
    lit = h > 0
    hp = np.maximum(h, _TINY_HEIGHT)  # vertices lie at local height -hp
    hp2 = hp * hp
    sx = sy = sz = 0.0
    for k in range(4):
        ex, ey = r[f"ex{k}"], r[f"ey{k}"]
        ax = r[f"vx{k}"] - x
        ay = r[f"vy{k}"] - y
        cz = ax * ey - ay * ex  # (a x b).z with b = a + edge
        dot = ax * (ax + ex) + ay * (ay + ey) + hp2  # a . b
        cn = np.sqrt(hp2 * r[f"e2{k}"] + cz * cz)  # |a x b| > 0
        f = np.arctan2(cn, dot) / cn  # theta / |a x b|
        sx = sx + f * ey
        sy = sy + f * ex
        sz = sz + f * cz
    s = np.where(lit, 0.25 / np.pi, 0.0).astype(hp.dtype)
    return _lobe(-s * hp * sx, s * hp * sy, -s * sz)


def _disk(b):
    """Exact irradiance vector of a circular disk of radius r: axial and radial components of
    the point-to-disk vector form factor, written without cancellation; one-sided."""
    x, y, h = b.local()
    r = b.rows
    lit = h > 0
    h = np.maximum(h, _TINY_HEIGHT)
    rho2 = x * x + y * y
    rho = np.sqrt(rho2)
    rd, rd2 = r["rd"], r["rd2"]
    h2 = h * h
    s = h2 + rho2 + rd2
    dd = np.sqrt(((rho - rd) ** 2 + h2) * ((rho + rd) ** 2 + h2))  # sqrt(s^2 - 4 r^2 rho^2)
    dd = np.maximum(dd, h * (rho + rd))
    g = np.where(lit, -0.5, 0.0).astype(h.dtype) * rd2  # -(pi / 2pi) r^2
    axial = g * (dd + h2 + (rd2 - rho2)) / ((dd + s) * dd)  # along the normal (< 0)
    radial = (2.0 * g) * h / (dd * (s + dd))  # times the offset (x, y)
    return _lobe(radial * x, radial * y, axial)


_MODELS = {"point": _sphere, "spot": _sphere, "rect": _rect, "quad": _quad, "disk": _disk}


class _Block:
    """Lazily computed per-pair geometry of one block: d = p - light (3 x (M, C)), |d|^2 and
    the light-frame coordinates (x, y, h) of planar lights (one BLAS product)."""

    def __init__(self, g: _Group, near: np.ndarray, p: np.ndarray, origin: np.ndarray, dtype):
        self.g, self.near, self.dtype = g, near, dtype
        self.origin = origin
        self.p = np.asfortranarray((p - self.origin).astype(dtype))  # (C, 3)
        self.lpos = (g.pos[near] - self.origin).astype(dtype)  # (M, 3)
        self.rows = {k: v[near].astype(dtype)[:, None] for k, v in g.rows.items()}
        self._d = self._d2 = None

    def d(self):
        if self._d is None:
            self._d = tuple(self.p[None, :, i] - self.lpos[:, i : i + 1] for i in range(3))
        return self._d

    def d2(self):
        if self._d2 is None:
            d = self.d()
            self._d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        return self._d2

    def local(self):
        """(x, y, h): coordinates in the light's frame (t1, t2, normal); sets |d|^2."""
        m = len(self.near)
        fr = self.g.frame[self.near]  # (M, 3, 3)
        basis = np.asfortranarray(fr.transpose(2, 1, 0).reshape(3, 3 * m).astype(self.dtype))
        offset = np.einsum("jik,jk->ij", fr, self.lpos).reshape(3 * m, 1).astype(self.dtype)
        loc = _gemm(self.p, basis).T - offset  # (3M, C)
        x, y, h = loc[:m], loc[m : 2 * m], loc[2 * m :]
        self._d2 = x * x + y * y + h * h
        return x, y, h


def _gemm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b through scipy's BLAS (Fortran-ordered operands avoid copies)."""
    return (_blas.sgemm if a.dtype == np.float32 else _blas.dgemm)(1.0, a, b)


def _near(g: _Group, pt: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """The candidate lights whose range sphere meets the bounding box of points pt (3, C)."""
    lo, hi = pt.min(axis=1), pt.max(axis=1)
    pos = g.pos[candidates]
    gap = np.maximum(np.maximum(lo - pos, pos - hi), 0.0)
    return candidates[np.einsum("mj,mj->m", gap, gap) < g.r2[candidates]]


def _evaluate_chunk(
    groups: list[_Group], p: np.ndarray, dtype, shadow: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    n = len(p)
    L0 = np.zeros((n, 3))
    L1 = np.zeros((n, 9))  # [point][channel * 3 + world axis]
    pt = np.ascontiguousarray(p.T)
    for g in groups:
        candidates = _near(g, pt, np.arange(len(g.pos)))
        if len(candidates) == 0:
            continue
        step = int(np.clip(_PAIR_BUDGET // len(candidates), 64, _CHUNK))
        for s in range(0, n, step):
            pb = p[s : s + step]
            near = _near(g, pt[:, s : s + step], candidates)
            if len(near) == 0:
                continue
            b = _Block(g, near, pb, pb[0], dtype)
            a0, a1 = _MODELS[g.model](b)
            far = b.d2().max(axis=1) > 0.25 * g.r2[near]  # lights whose window is not 1 here
            if np.any(far):
                t = _clamp01(4.0 / 3.0 - b.d2() * b.rows["win"])
                w = t * t * (3.0 - 2.0 * t)
                a0 = a0 * w
                a1 = tuple(a * w for a in a1)
            if shadow is not None:  # baked shadow factor per light and point
                f = shadow[s : s + step][:, g.index[near]].T.astype(dtype)
                a0 = a0 * f
                a1 = tuple(a * f for a in a1)
            col = g.colour[near]
            L0[s : s + step] += _gemm(a0.T, np.asfortranarray((col * _L0_MARGIN).astype(dtype)))
            # L1[:, c, k] += sum_j a1_i[j] col[j, c] frame[j, i, k]: the rotation to world axes
            # rides in the BLAS product, with weights (M, 9) per frame axis i
            fr = g.frame[near]
            for i in range(3):
                wts = (col[:, :, None] * fr[:, i, None, :]).reshape(len(near), 9)
                L1[s : s + step] += _gemm(a1[i].T, np.asfortranarray(wts.astype(dtype)))
    return L0, L1.reshape(n, 3, 3)


def _morton_order(points: np.ndarray) -> np.ndarray:
    """Permutation putting points in Morton (Z-curve) order of a 1024^3 grid over their bounds."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    cell = ((points - lo) / np.maximum(hi - lo, 1e-300) * 1023.0).astype(np.uint64)
    code = np.zeros(len(points), dtype=np.uint64)
    for axis in range(3):
        v = cell[:, axis]
        v = (v | (v << np.uint64(16))) & np.uint64(0x030000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x0300F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x030C30C3)
        v = (v | (v << np.uint64(2))) & np.uint64(0x09249249)
        code |= v << np.uint64(axis)
    return np.argsort(code, kind="stable")


def evaluate_lights(
    lights: list[PackedLight],
    points: np.ndarray,
    *,
    threads: int | None = None,
    dtype=np.float32,
    shadow: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) of packed lights at world points (N, 3) (stage units).

    Radiance units of the lights' colour; E(n)/pi ~= L0 + dot(L1, n); L1[:, c, :] is the
    vector of colour channel c.  Vectorised over points and lights (chunks of points on
    `threads` threads, default all cores); float32 arithmetic (dtype=np.float64 for checks).
    shadow: optional (N, len(lights)) factor in [0, 1] multiplying each light's L0 and L1 at
    each point (the baked shadow mask, shadowatlas.light_factors); None: unshadowed."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        raise ValueError("evaluate_lights: points must be finite")
    n = len(points)
    if shadow is not None:
        shadow = np.asarray(shadow, np.float64)
        if shadow.shape != (n, len(lights)) or not np.all(np.isfinite(shadow)):
            raise ValueError(
                f"evaluate_lights: shadow must be finite with shape {(n, len(lights))}, got {shadow.shape}"
            )
    L0 = np.zeros((n, 3))
    L1 = np.zeros((n, 3, 3))
    groups = _groups(lights)
    if n == 0 or not groups:
        return L0, L1
    order = _morton_order(points) if n > 64 else np.arange(n)
    sorted_points = points[order]
    sorted_shadow = None if shadow is None else shadow[order]
    out0 = np.empty((n, 3))
    out1 = np.empty((n, 3, 3))

    def run(start):
        stop = min(start + _CHUNK, n)
        sh = None if sorted_shadow is None else sorted_shadow[start:stop]
        out0[start:stop], out1[start:stop] = _evaluate_chunk(groups, sorted_points[start:stop], dtype, sh)

    starts = range(0, n, _CHUNK)
    threads = threads or os.cpu_count() or 1
    if threads == 1 or len(starts) == 1:
        for s in starts:
            run(s)
    else:
        with ThreadPoolExecutor(min(threads, len(starts))) as pool:
            list(pool.map(run, starts))
    L0[order] = out0
    L1[order] = out1
    return L0, L1


def irradiance(lights: list[PackedLight], points: np.ndarray, normals: np.ndarray, **kw) -> np.ndarray:
    """(N, 3) L0 + dot(L1, n) = E/pi for unit normals n: what a shader computes."""
    L0, L1 = evaluate_lights(lights, points, **kw)
    return L0 + np.einsum("ncj,nj->nc", L1, np.asarray(normals, dtype=np.float64).reshape(-1, 3))


def light_factors(lights: list[PackedLight], slot_masks: np.ndarray) -> np.ndarray | None:
    """(N, M) shadow factor of each light at each point from the sampled mask channels
    slot_masks (N, 4) (1 where no mask); None when no light has a slot."""
    slots = np.array([lt.shadow_slot for lt in lights], np.int64)
    if not np.any(slots >= 0):
        return None
    out = np.ones((len(slot_masks), len(lights)))
    on = np.nonzero(slots >= 0)[0]
    out[:, on] = np.clip(slot_masks[:, slots[on]], 0.0, 1.0)
    return out
