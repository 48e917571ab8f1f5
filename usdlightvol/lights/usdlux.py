"""UsdLux lights: radiometry from the UsdLux spec, and sampling for next-event estimation.

Radiance (nits) = intensity * 2^exposure * color (* blackbody(colorTemperature) when enabled),
divided by the world-space surface area (stage units^2) when inputs:normalize is on
(DistantLight: by pi sin^2(angle/2)).  UsdLux lights are not geometry: they neither occlude
nor reflect, and rays pass through them.

The one light interface (pbrt-v4's Light, vectorised over points):
- `sample(p, u)`: per receiver point p a direction wi toward the light, the distance to the
  sampled point (inf for distant and dome lights), `value` = Li / pdf in radiance x steradian
  (for a delta light: the irradiance normal to wi) and `pdf` (per steradian; inf for delta
  lights).  A probe adds value / 4pi to L0 and value * wi / 2pi to L1; a Lambertian surface
  reflects albedo / pi * value * cos.
- `pdf(p, wi)`: the solid-angle pdf of `sample` from p toward wi (0 where wi misses it).
- `hit(o, d)`: (distance, radiance) a ray sees on the light (inf, 0 where it misses or sees
  the back of a one-sided emitter); `hittable` says whether rays can find the light at all
  (area, sphere and dome lights: yes; point and distant lights: no, light sampling alone).
  The DomeLight is hit by rays that escape the scene (`radiance_along`).
- `power()`: emitted flux (RGB, watts-like: radiance x area x pi); `bounds()` the centre and
  radius the light sampler's BVH bounds it with; infinite lights give `irradiance_bound`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from usdlightvol.errors import BakeError
from usdlightvol.lights.dome import DomeMap, resolve_format
from usdlightvol.numeric import kernels, sampling
from usdlightvol.options import SPHERICAL_RECT_MIN_SOLID_ANGLE
from usdlightvol.usd.volumes import gf_to_numpy


@dataclass
class LightSample:
    wi: np.ndarray  # (N, 3) unit direction from receiver to light
    dist: np.ndarray  # (N,) distance to the sampled point (inf: distant)
    value: np.ndarray  # (N, 3) Li / pdf (0 where the sample is invalid)
    pdf: np.ndarray | None = None  # (N,) solid-angle pdf (inf: delta light)


@dataclass
class Shaping:
    """ShapingAPI: focus, focusTint, cone angle (degrees) and softness, about `axis` (world)."""

    axis: np.ndarray
    focus: float = 0.0
    focus_tint: np.ndarray = field(default_factory=lambda: np.zeros(3))
    cone_angle: float = 180.0
    softness: float = 0.0

    def factor(self, emit_dir: np.ndarray) -> np.ndarray:
        """(N, 3) RGB multiplier for emission directions emit_dir (unit, from light outward)."""
        c = np.clip(emit_dir @ self.axis, -1.0, 1.0)
        out = np.ones((len(c), 3))
        if self.focus > 0:
            f = np.abs(c) ** self.focus
            out = self.focus_tint[None, :] * (1.0 - f[:, None]) + f[:, None]
        if self.cone_angle < 180.0:
            off = np.arccos(c)
            cut = np.radians(self.cone_angle)
            start = cut * (1.0 - np.clip(self.softness, 0.0, 1.0))
            if cut > start:
                t = np.clip((off - start) / (cut - start), 0.0, 1.0)
                m = 1.0 - t * t * (3.0 - 2.0 * t)
            else:
                m = np.ones_like(off)
            m = np.where(off > cut, 0.0, m)
            out = out * m[:, None]
        return out


@dataclass
class Light:
    """Base: one UsdLux light in the (origin-shifted) bake frame."""

    path: str
    radiance: np.ndarray  # (3,) emitted radiance, nits (see module doc)
    shaping: Shaping | None = None
    link: Any = None  # Usd.CollectionMembershipQuery (pxr, untyped) or None = all

    kind = "light"
    delta = False  # a delta light (point, distant of angle 0): light sampling alone
    hittable = False  # rays can find it (area, sphere, dome)
    infinite = False  # infinitely far (distant, dome)
    light_sampled = True  # picked by the light sampler (a constant dome is not: see DomeLight)

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        raise NotImplementedError

    def pdf(self, p: np.ndarray, wi: np.ndarray) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` from points p toward unit directions wi."""
        return np.full(len(p), np.inf if self.delta else 0.0)

    def hit(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance (N,), radiance (N, 3)) seen along rays o + t d (inf, 0: no hit)."""
        return np.full(len(o), np.inf), np.zeros((len(o), 3))

    def power(self) -> np.ndarray:
        """(3,) emitted flux (radiance x area x pi; a point: 4 pi I)."""
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, float]:
        """(centre (3,), radius) enclosing the emitter (infinite lights: origin, inf)."""
        return np.zeros(3), np.inf

    def irradiance_bound(self, points: np.ndarray, half: np.ndarray) -> np.ndarray:
        """(C,) irradiance (summed over RGB) an infinite light gives at most (the light
        sampler's weight for it against the finite lights' tree)."""
        raise NotImplementedError

    def illuminates(self, path: str) -> bool:
        return self.link is None or self.link.IsPathIncluded(path)

    def _shape(self, emit_dir: np.ndarray) -> np.ndarray:
        if self.shaping is None:
            return np.broadcast_to(self.radiance, emit_dir.shape).copy()
        return self.radiance[None, :] * self.shaping.factor(emit_dir)

    def translate(self, offset: np.ndarray) -> None:
        """Move into the bake frame (positions minus offset)."""


@dataclass
class PointLight(Light):
    """SphereLight with treatAsPoint (or radius 0): radiant intensity I = L pi r^2, i.e. the
    far field of the sphere it stands for (normalize: I = intensity / 4).  Irradiance is
    I / max(d, min_distance)^2: min_distance is the sphere's radius (or, for radius 0, set by
    the scene to a small fraction of its size), so a receiver on the light stays finite."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    min_distance: float = 0.0
    kind = "point"
    delta = True

    def sample(self, p, u):
        wi, dist, inv_r2 = point_geometry(p, self.position, self.min_distance)
        return LightSample(wi, dist, self._shape(-wi) * inv_r2[:, None], np.full(len(p), np.inf))

    def power(self):
        return 4.0 * np.pi * self.radiance

    def bounds(self):
        return self.position.copy(), float(self.min_distance)

    def translate(self, offset):
        self.position = self.position - offset


@dataclass
class SphereLight(Light):
    """Emits outward from a sphere; sampled uniformly in the cone it subtends.  A receiver
    inside the sphere gets nothing (the surface emits outward only)."""

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.5
    kind = "sphere"
    hittable = True

    def sample(self, p, u):
        c, r = np.tile(self.centre, (len(p), 1)), np.full(len(p), float(self.radius))
        wi, dist, solid = kernels.sphere_sample(np.ascontiguousarray(p, np.float64), np.ascontiguousarray(u), c, r)
        value = self._shape(-wi) * solid[:, None]
        with np.errstate(divide="ignore"):
            pdf = np.where(solid > 0, 1.0 / np.where(solid > 0, solid, 1.0), 0.0)
        return LightSample(wi, dist, value, pdf)

    def pdf(self, p, wi):
        c, r = np.tile(self.centre, (len(p), 1)), np.full(len(p), float(self.radius))
        return kernels.sphere_pdf(np.ascontiguousarray(p, np.float64), np.ascontiguousarray(wi, np.float64), c, r)

    def hit(self, o, d):
        t = sphere_hit(o, d, self.centre, self.radius)
        rad = np.where(np.isfinite(t)[:, None], self._shape(-d), 0.0)
        return t, rad

    def power(self):
        return self.radiance * 4.0 * np.pi**2 * self.radius**2

    def bounds(self):
        return self.centre.copy(), float(self.radius)

    def translate(self, offset):
        self.centre = self.centre - offset


@dataclass
class AreaLight(Light):
    """Rect, disk or cylinder (one-sided, emitting along `normal` for rect and disk; outward
    for the cylinder); a rect is sampled by solid angle where it looks large (see sample), the
    others uniformly by area."""

    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ex: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0]))  # world half-extent axes
    ey: np.ndarray = field(default_factory=lambda: np.array([0, 1.0, 0]))
    ez: np.ndarray = field(default_factory=lambda: np.array([0, 0, 1.0]))
    shape: str = "rect"  # rect | disk | cylinder
    # sr: receivers that see a rect under at least this solid angle sample it as a spherical
    # rectangle, the rest by area (the bake's option spherical_rect_min_solid_angle)
    min_solid_angle: float = SPHERICAL_RECT_MIN_SOLID_ANGLE
    kind = "area"

    @property
    def area(self) -> float:
        cross = np.linalg.norm(np.cross(self.ex, self.ey))
        if self.shape == "rect":
            return float(4.0 * cross)
        if self.shape == "disk":
            return float(np.pi * cross)
        # cylinder: length 2|ex|, radius mean(|ey|, |ez|)
        r = 0.5 * (np.linalg.norm(self.ey) + np.linalg.norm(self.ez))
        return float(2.0 * np.pi * r * 2.0 * np.linalg.norm(self.ex))

    def points(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Uniform points on the emitter and their unit emitting normals."""
        if self.shape == "rect":
            q = self.centre + (2 * u[:, :1] - 1) * self.ex + (2 * u[:, 1:2] - 1) * self.ey
            n = np.broadcast_to(_unit(-np.cross(self.ex, self.ey)), q.shape)
        elif self.shape == "disk":
            d = sampling.concentric_disk(u)
            q = self.centre + d[:, :1] * self.ex + d[:, 1:2] * self.ey
            n = np.broadcast_to(_unit(-np.cross(self.ex, self.ey)), q.shape)
        else:
            phi = 2.0 * np.pi * u[:, 1:2]
            radial = np.cos(phi) * self.ey + np.sin(phi) * self.ez
            q = self.centre + (2 * u[:, :1] - 1) * self.ex + radial
            n = radial / np.linalg.norm(radial, axis=1, keepdims=True)
        return q, n

    hittable = True

    @property
    def normal(self) -> np.ndarray:
        """Unit emitting normal of a rect or disk."""
        return _unit(-np.cross(self.ex, self.ey))

    def sample(self, p, u):
        """Rect: uniform in the solid angle it subtends (spherical rectangle sampling, Urena
        et al. 2013; value = L x solid angle, noise-free L0 next to the light) where that is at
        least min_solid_angle, else uniform by area (kernels.rect_sample); disk and cylinder:
        uniform by area."""
        if self.shape == "rect":
            wi, dist, fac, pdf = kernels.rect_sample(
                np.ascontiguousarray(p, np.float64),
                np.ascontiguousarray(u),
                self.centre,
                self.ex,
                self.ey,
                self.min_solid_angle,
            )
            value = fac[:, None] * self.radiance if self.shaping is None else self._shape(-wi) * fac[:, None]
            return LightSample(wi, dist, value, pdf)
        return self._sample_area(p, u)

    def power(self):
        return self.radiance * self.area * np.pi

    def bounds(self):
        return self.centre.copy(), float(
            np.linalg.norm(self.ex)
            + np.linalg.norm(self.ey)
            + (np.linalg.norm(self.ez) if self.shape == "cylinder" else 0.0)
        )

    def hit(self, o, d):
        """The emitting surface along rays: (t, radiance), inf / 0 on a miss or its back."""
        if self.shape == "rect":
            t = kernels.rect_hit(
                np.ascontiguousarray(o, np.float64),
                np.ascontiguousarray(d, np.float64),
                np.full(len(o), np.inf),
                self.centre,
                self.ex,
                self.ey,
            )
            rad = np.zeros((len(o), 3))
            on = np.nonzero(np.isfinite(t))[0]
            rad[on] = self._shape(-d[on])
            return t, rad
        if self.shape == "cylinder":
            t, _ = self._hit_cylinder(o, d)
        else:
            n = self.normal
            denom = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((self.centre - o) @ n) / denom
            t = np.where(np.isfinite(t) & (denom < 0) & (t > 0), t, np.inf)
            q = o + d * np.where(np.isfinite(t), t, 0.0)[:, None] - self.centre
            a = q @ self.ex / (self.ex @ self.ex)
            b = q @ self.ey / (self.ey @ self.ey)
            t = np.where(a * a + b * b <= 1, t, np.inf)  # the disk
        rad = np.where(np.isfinite(t)[:, None], self._shape(-d), 0.0)
        return t, rad

    def _hit_cylinder(self, o, d):
        """(t, unit radial normal at the hit) of the outer side of the tube facing the ray."""
        q = o - self.centre
        sx, sy, sz = (self.ex @ self.ex), (self.ey @ self.ey), (self.ez @ self.ez)
        qx, qy, qz = q @ self.ex / sx, q @ self.ey / sy, q @ self.ez / sz
        dx, dy, dz = d @ self.ex / sx, d @ self.ey / sy, d @ self.ez / sz
        a = dy * dy + dz * dz
        b = qy * dy + qz * dz
        c = qy * qy + qz * qz - 1.0
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        x = qx + t * dx
        ok = (a > 0) & (disc >= 0) & (c > 0) & (t > 0) & (np.abs(x) <= 1.0)
        t = np.where(ok, t, np.inf)
        tt = np.where(ok, t, 0.0)
        radial = (qy + tt * dy)[:, None] * self.ey + (qz + tt * dz)[:, None] * self.ez
        n = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-300)
        return t, n

    def pdf(self, p, wi):
        if self.shape == "rect":
            return kernels.rect_pdf(
                np.ascontiguousarray(p, np.float64),
                np.ascontiguousarray(wi, np.float64),
                self.centre,
                self.ex,
                self.ey,
                self.min_solid_angle,
            )
        if self.shape == "cylinder":
            t, n = self._hit_cylinder(p, wi)
        else:
            t, _ = self.hit(p, wi)
            n = np.broadcast_to(self.normal, p.shape)
        ok = np.isfinite(t)
        tt = np.where(ok, t, 0.0)
        cos_l = np.abs(np.einsum("ij,ij->i", wi, n))
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(ok & (cos_l > 0), tt * tt / (self.area * np.where(cos_l > 0, cos_l, 1.0)), 0.0)

    def _sample_area(self, p, u):
        """Uniform by area: value = L A cos_l / d^2."""
        q, n = self.points(u)
        d = q - p
        dist = np.linalg.norm(d, axis=1)
        dist_safe = np.maximum(dist, 1e-12)
        wi = d / dist_safe[:, None]
        cos_l = -np.einsum("ij,ij->i", wi, n)
        geom = np.where(cos_l > 0, self.area * cos_l / dist_safe**2, 0.0)
        with np.errstate(divide="ignore"):
            pdf = np.where(geom > 0, 1.0 / np.where(geom > 0, geom, 1.0), 0.0)
        return LightSample(wi, dist, self._shape(-wi) * geom[:, None], pdf)

    def translate(self, offset):
        self.centre = self.centre - offset


@dataclass
class DistantLight(Light):
    """Light from a distant disk of angular diameter `angle` (radians) around `direction`
    (unit, toward the light).  angle 0 is a delta light whose irradiance normal to it is the
    radiance value (lux with normalize, as the UsdLux spec's sizeFactor implies)."""

    direction: np.ndarray = field(default_factory=lambda: np.array([0, 0, 1.0]))
    angle: float = 0.0
    kind = "distant"
    infinite = True

    @property
    def delta(self) -> bool:  # type: ignore[override]
        return self.angle <= 0

    def _one_minus_cos(self) -> float:
        return 1.0 - np.cos(min(self.angle / 2.0, np.pi))

    def sample(self, p, u):
        n = len(p)
        if self.delta:
            wi = np.broadcast_to(self.direction, (n, 3)).copy()
            value = np.broadcast_to(self.radiance, (n, 3)).copy()
            pdf = np.full(n, np.inf)
        else:
            omc = self._one_minus_cos()
            wi = sampling.uniform_cone(u, np.broadcast_to(self.direction, (n, 3)), 1.0 - omc)
            value = np.broadcast_to(self.radiance * 2.0 * np.pi * omc, (n, 3)).copy()
            pdf = np.full(n, 1.0 / (2.0 * np.pi * omc))
        return LightSample(wi, np.full(n, np.inf), value, pdf)

    def pdf(self, p, wi):
        if self.delta:
            return np.full(len(p), np.inf)
        omc = self._one_minus_cos()
        return np.where(wi @ self.direction >= 1.0 - omc, 1.0 / (2.0 * np.pi * omc), 0.0)

    def irradiance_bound(self, points, half):
        e = self.radiance if self.delta else self.radiance * 2.0 * np.pi * self._one_minus_cos()
        return np.full(len(points), float(np.sum(e)))


@dataclass
class DomeLight(Light):
    """Radiance from infinitely far away, seen by rays that escape the scene and
    importance-sampled over its texture (dome.DomeMap; uniform over the sphere without one).
    `texture` is an (H, W, 3) image in `layout` (dome.FORMATS) or None; `to_dome` rotates world
    directions into the dome's Y-up frame (latitude +pi/2 = +Y, longitude 0 = +Z, longitude
    +pi/2 = +X)."""

    texture: np.ndarray | None = None
    to_dome: np.ndarray = field(default_factory=lambda: np.eye(3))
    layout: str = "latlong"
    kind = "dome"
    hittable = True
    infinite = True

    @property
    def light_sampled(self) -> bool:  # type: ignore[override]
        """A constant dome is left to direction sampling alone: the probe's uniform and a
        surface's cosine sampling already match it exactly (the limit of pbrt's compensated
        distribution), so light sampling it would only add noise."""
        return self.texture is not None

    @property
    def map(self) -> DomeMap | None:
        if self.texture is None:
            return None
        if getattr(self, "_map", None) is None:
            self._map = DomeMap(self.texture, self.layout, self.radiance)
        return self._map

    def sample(self, p, u):
        n = len(p)
        if self.map is None:
            wi = sampling.uniform_sphere(u)
            pdf = np.full(n, 1.0 / (4.0 * np.pi))
        else:
            local, pdf = self.map.sample(u)
            wi = local @ self.to_dome  # dome frame -> world (to_dome is a rotation)
        with np.errstate(divide="ignore"):
            value = np.where((pdf > 0)[:, None], self.radiance_along(wi) / np.where(pdf > 0, pdf, 1.0)[:, None], 0.0)
        return LightSample(wi, np.full(n, np.inf), value, pdf)

    def pdf(self, p, wi):
        if self.map is None:
            return np.full(len(wi), 1.0 / (4.0 * np.pi))
        return self.map.pdf(wi @ self.to_dome.T)

    def irradiance_bound(self, points, half):
        return np.full(len(points), float(np.pi * self.mean_radiance().sum()))

    def mean_radiance(self) -> np.ndarray:
        dome_map = self.map
        if dome_map is None:
            return self.radiance.copy()
        return self.radiance * dome_map.mean

    def radiance_along(self, d: np.ndarray) -> np.ndarray:
        """(N, 3) radiance arriving from world directions d (unit)."""
        dome_map = self.map
        if dome_map is None:
            return np.broadcast_to(self.radiance, d.shape).copy()
        return dome_map.lookup(d @ self.to_dome.T) * self.radiance[None, :]


# ---------------------------------------------------------------------------------------------
# Shape geometry as array functions (one light or, gathered per point, many of one kind)


def point_geometry(p, position, min_distance):
    """(wi, dist, 1 / max(dist, min_distance)^2) toward point lights at `position`."""
    d = position - p
    dist = np.linalg.norm(d, axis=1)
    wi = np.where(dist[:, None] > 0, d / np.maximum(dist, 1e-300)[:, None], np.array([0.0, 0.0, 1.0]))
    r = np.maximum(dist, np.maximum(min_distance, 1e-300))
    return wi, dist, 1.0 / (r * r)


def sphere_hit(o, d, centre, radius):
    """Distance to the first (outside) intersection of rays with spheres; inf if none or if
    the origin is inside (the surface emits outward only)."""
    oc = o - centre
    b = np.einsum("ij,ij->i", oc, d)
    c = np.einsum("ij,ij->i", oc, oc) - radius**2
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((c > 0) & (disc >= 0) & (t > 0), t, np.inf)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


# ---------------------------------------------------------------------------------------------
# Reading lights from a stage


def base_radiance(prim: Usd.Prim, time) -> np.ndarray:
    """intensity * 2^exposure * color (* blackbody) * inputs:diffuse (the spec's multiplier
    of the diffuse response, which is all a bake sees): emission before normalisation."""
    light = UsdLux.LightAPI(prim)
    intensity = float(light.GetIntensityAttr().Get(time))
    exposure = float(light.GetExposureAttr().Get(time))
    color = np.array(light.GetColorAttr().Get(time), dtype=np.float64)
    value = intensity * 2.0**exposure * color * float(light.GetDiffuseAttr().Get(time))  # diffuse multiplier
    if light.GetEnableColorTemperatureAttr().Get(time):
        value = value * np.array(UsdLux.BlackbodyTemperatureAsRgb(float(light.GetColorTemperatureAttr().Get(time))))
    if not np.all(np.isfinite(value)):
        raise BakeError(f"{prim.GetPath()}: light emission is not finite ({value.tolist()})")
    return value


def _normalize(prim, time) -> bool:
    return bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(time))


def _shaping(prim: Usd.Prim, time, axis: np.ndarray) -> Shaping | None:
    if not prim.HasAPI(UsdLux.ShapingAPI):
        return None
    s = UsdLux.ShapingAPI(prim)
    return Shaping(
        axis=axis,
        focus=float(s.GetShapingFocusAttr().Get(time) or 0.0),
        focus_tint=np.array(s.GetShapingFocusTintAttr().Get(time) or (0, 0, 0), dtype=np.float64),
        cone_angle=float(s.GetShapingConeAngleAttr().Get(time)),
        softness=float(s.GetShapingConeSoftnessAttr().Get(time) or 0.0),
    )


def _link(prim: Usd.Prim):
    coll = UsdLux.LightAPI(prim).GetLightLinkCollectionAPI()
    query = coll.ComputeMembershipQuery()
    include_root = coll.GetIncludeRootAttr().Get()
    if include_root and not coll.GetExcludesRel().GetTargets() and not coll.GetIncludesRel().GetTargets():
        return None
    return query


def read_light(prim: Usd.Prim, xf: UsdGeom.XformCache, time, load_texture) -> Light | None:
    """One UsdLux light prim -> Light (None for light types without emission here)."""
    path = str(prim.GetPath())
    m = gf_to_numpy(xf.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(m)):
        raise BakeError(f"{path}: light transform is not finite")
    centre = m[3, :3].copy()
    ax = m[:3, :3]
    axis = -ax[2] / max(np.linalg.norm(ax[2]), 1e-300)  # primary axis: local -Z
    L = base_radiance(prim, time)
    norm = _normalize(prim, time)
    link = _link(prim)
    shaping = _shaping(prim, time, axis)
    if prim.IsA(UsdLux.SphereLight):
        sl = UsdLux.SphereLight(prim)
        r = abs(float(sl.GetRadiusAttr().Get(time))) * float(np.mean(np.linalg.norm(ax, axis=1)))
        if sl.GetTreatAsPointAttr().Get(time) or r <= 0:
            intensity = L / 4.0 if norm else L * np.pi * r * r
            return PointLight(path, intensity, shaping, link, position=centre, min_distance=r)
        if norm:
            L = L / (4.0 * np.pi * r * r)
        return SphereLight(path, L, shaping, link, centre=centre, radius=r)
    for name in ("inputs:width", "inputs:height", "inputs:radius", "inputs:length", "inputs:angle"):
        attr = prim.GetAttribute(name)
        value = attr.Get(time) if attr else None
        if value is not None and not np.isfinite(value):
            raise BakeError(f"{path}: {name} is not finite ({value})")
    if prim.IsA(UsdLux.RectLight) or prim.IsA(UsdLux.DiskLight) or prim.IsA(UsdLux.CylinderLight):
        if prim.IsA(UsdLux.RectLight):
            rl = UsdLux.RectLight(prim)
            w, h = abs(float(rl.GetWidthAttr().Get(time))), abs(float(rl.GetHeightAttr().Get(time)))
            light = AreaLight(
                path, L, shaping, link, centre=centre, ex=ax[0] * w / 2, ey=ax[1] * h / 2, ez=ax[2], shape="rect"
            )
        elif prim.IsA(UsdLux.DiskLight):
            r = abs(float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(time)))
            light = AreaLight(path, L, shaping, link, centre=centre, ex=ax[0] * r, ey=ax[1] * r, ez=ax[2], shape="disk")
        else:
            cl = UsdLux.CylinderLight(prim)
            length, r = abs(float(cl.GetLengthAttr().Get(time))), abs(float(cl.GetRadiusAttr().Get(time)))
            light = AreaLight(
                path,
                L,
                shaping,
                link,
                centre=centre,
                ex=ax[0] * length / 2,
                ey=ax[1] * r,
                ez=ax[2] * r,
                shape="cylinder",
            )
        if light.area <= 0 or not np.isfinite(light.area):
            return None
        if light.shape != "cylinder" and np.dot(np.cross(light.ex, light.ey), light.ez) < 0:
            light.ey = -light.ey  # mirrored transform: same shape, emitting side stays local -Z
        if norm:
            light.radiance = light.radiance / light.area
        return light
    if prim.IsA(UsdLux.DistantLight):
        angle = float(np.radians(np.clip(UsdLux.DistantLight(prim).GetAngleAttr().Get(time), 0.0, 360.0)))
        half = min(angle / 2.0, np.pi)
        if norm and half > 0:
            s2 = np.sin(half) ** 2
            L = L / ((s2 if half <= np.pi / 2 else 2.0 - s2) * np.pi)
        direction = ax[2] / np.linalg.norm(ax[2])  # light travels along -Z
        return DistantLight(path, L, None, link, direction=direction, angle=angle)
    if prim.IsA(UsdLux.DomeLight) or prim.GetTypeName() == "DomeLight_1":
        tex_attr = prim.GetAttribute("inputs:texture:file")
        texture, layout = None, "latlong"
        if tex_attr and tex_attr.Get(time) and tex_attr.Get(time).path:
            texture = load_texture(tex_attr, path)
            fmt = prim.GetAttribute("inputs:texture:format")
            layout = resolve_format(fmt.Get(time) if fmt else "automatic", tex_attr.Get(time).resolvedPath or "", path)
        rot = ax / np.linalg.norm(ax, axis=1, keepdims=True)  # rows: dome axes in world
        to_dome = rot  # world dir d -> local: d @ rot.T
        pole = prim.GetAttribute("poleAxis").Get() if prim.GetTypeName() == "DomeLight_1" else "Y"
        if pole == "scene":
            pole = str(UsdGeom.GetStageUpAxis(prim.GetStage()))
        if pole == "Z":  # Y-up lat-long frame from a Z-up one: (x, y, z) -> (x, z, -y)
            to_dome = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ rot
        return DomeLight(path, L, None, link, texture=texture, to_dome=to_dome, layout=layout)
    return None


def with_solid_angle_threshold(light: Light, min_solid_angle: float) -> Light:
    """`light` itself, or for a rect light with another threshold, a copy that samples by solid
    angle where a receiver sees it under at least min_solid_angle (sr)."""
    if isinstance(light, AreaLight) and light.shape == "rect" and light.min_solid_angle != min_solid_angle:
        return dataclasses.replace(light, min_solid_angle=float(min_solid_angle))
    return light
