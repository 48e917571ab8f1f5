"""UsdLux lights: radiometry from the UsdLux spec, and sampling for next-event estimation.

Radiance (nits) = intensity * 2^exposure * color (* blackbody(colorTemperature) when enabled),
divided by the world-space surface area (stage units^2) when inputs:normalize is on
(DistantLight: by pi sin^2(angle/2)).  UsdLux lights are not geometry: they neither occlude
nor reflect; they are reached only through `sample` (and, for the DomeLight, by rays that
escape the scene).

`Light.sample(p, u)` returns for each receiver point p a direction wi toward the light, the
distance to the sampled point (inf for distant lights) and `value` = Li / pdf(wi) in
radiance x steradian (for a delta light: the irradiance normal to wi).  So a probe adds
value / 4pi to L0 and value * wi / 2pi to L1, and a Lambertian surface reflects
albedo / pi * value * cos.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from . import sampling
from .errors import BakeError
from .volumes import gf_to_numpy


SPHERICAL_RECT_MIN_SOLID_ANGLE = 0.02   # sr; below this, area sampling is as good and cheaper


@dataclass
class LightSample:
    wi: np.ndarray      # (N, 3) unit direction from receiver to light
    dist: np.ndarray    # (N,) distance to the sampled point (inf: distant)
    value: np.ndarray   # (N, 3) Li / pdf (0 where the sample is invalid)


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
    radiance: np.ndarray                    # (3,) emitted radiance, nits (see module doc)
    shaping: Shaping | None = None
    link: object | None = None              # Usd.CollectionMembershipQuery or None = all

    kind = "light"

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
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

    def sample(self, p, u):
        d = self.position[None, :] - p
        dist = np.linalg.norm(d, axis=1)
        wi = np.where(dist[:, None] > 0, d / np.maximum(dist, 1e-300)[:, None], np.array([0.0, 0.0, 1.0]))
        r = np.maximum(dist, max(self.min_distance, 1e-300))
        return LightSample(wi, dist, self._shape(-wi) / (r * r)[:, None])

    def translate(self, offset):
        self.position = self.position - offset


@dataclass
class SphereLight(Light):
    """Emits outward from a sphere; sampled uniformly in the cone it subtends.  A receiver
    inside the sphere gets nothing (the surface emits outward only)."""
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.5
    kind = "sphere"

    def sample(self, p, u):
        d = self.centre[None, :] - p
        dc = np.linalg.norm(d, axis=1)
        outside = dc > self.radius
        dc_safe = np.where(outside, dc, 1.0)
        axis = d / dc_safe[:, None]
        s2 = np.minimum((self.radius / dc_safe) ** 2, 1.0)
        one_minus_cos = s2 / (1.0 + np.sqrt(1.0 - s2))        # 1 - cos(theta_max), stable
        wi = sampling.uniform_cone(u, axis, 1.0 - one_minus_cos)
        b = np.einsum("ij,ij->i", wi, axis) * dc_safe
        disc = np.maximum(self.radius ** 2 - (dc_safe ** 2 - b * b), 0.0)
        t = np.maximum(b - np.sqrt(disc), 0.0)
        solid = 2.0 * np.pi * one_minus_cos
        value = self._shape(-wi) * solid[:, None]
        value[~outside] = 0.0
        return LightSample(wi, np.where(outside, t, 0.0), value)

    def translate(self, offset):
        self.centre = self.centre - offset


@dataclass
class AreaLight(Light):
    """Rect, disk or cylinder, sampled uniformly by area (one-sided, emitting along `normal`
    for rect and disk; outward for the cylinder)."""
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ex: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0]))   # world half-extent axes
    ey: np.ndarray = field(default_factory=lambda: np.array([0, 1.0, 0]))
    ez: np.ndarray = field(default_factory=lambda: np.array([0, 0, 1.0]))
    shape: str = "rect"                     # rect | disk | cylinder
    kind = "area"

    @property
    def area(self) -> float:
        cross = np.linalg.norm(np.cross(self.ex, self.ey))
        if self.shape == "rect":
            return 4.0 * cross
        if self.shape == "disk":
            return np.pi * cross
        # cylinder: length 2|ex|, radius mean(|ey|, |ez|)
        r = 0.5 * (np.linalg.norm(self.ey) + np.linalg.norm(self.ez))
        return 2.0 * np.pi * r * 2.0 * np.linalg.norm(self.ex)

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

    def sample(self, p, u):
        if self.shape == "rect":
            return self._sample_rect(p, u)
        return self._sample_area(p, u)

    def _sample_area(self, p, u):
        """Uniform by area: value = L A cos_l / d^2."""
        q, n = self.points(u)
        d = q - p
        dist = np.linalg.norm(d, axis=1)
        dist_safe = np.maximum(dist, 1e-12)
        wi = d / dist_safe[:, None]
        cos_l = -np.einsum("ij,ij->i", wi, n)
        geom = np.where(cos_l > 0, self.area * cos_l / dist_safe ** 2, 0.0)
        return LightSample(wi, dist, self._shape(-wi) * geom[:, None])

    def _sample_rect(self, p, u):
        """Uniform in the solid angle the rectangle subtends (spherical rectangle sampling,
        Urena et al. 2013), so value = L * solid angle: noise-free L0 even for a receiver next
        to the light.  Where the solid angle is tiny the area sampler is used (it is then
        accurate, and the spherical formulas lose precision)."""
        lx, ly = 2.0 * np.linalg.norm(self.ex), 2.0 * np.linalg.norm(self.ey)
        x, y = self.ex / (lx / 2), self.ey / (ly / 2)
        z = np.cross(x, y)                       # the light emits along -z
        # cheap solid-angle estimate from the centre decides who needs the spherical sampler
        dc = self.centre[None, :] - p
        dc2 = np.einsum("ij,ij->i", dc, dc)
        near = (dc @ z) * lx * ly > SPHERICAL_RECT_MIN_SOLID_ANGLE * dc2 * np.sqrt(dc2)
        if not near.any():
            return self._sample_area(p, u)
        if near.all():
            return self._sample_rect_spherical(p, u, x, y, z, lx, ly)
        out = LightSample(np.empty_like(p), np.empty(len(p)), np.empty((len(p), 3)))
        for sel, sampler in ((np.nonzero(near)[0], lambda a, b: self._sample_rect_spherical(a, b, x, y, z, lx, ly)),
                             (np.nonzero(~near)[0], self._sample_area)):
            sub = sampler(p[sel], u[sel])
            out.wi[sel], out.dist[sel], out.value[sel] = sub.wi, sub.dist, sub.value
        return out

    def _sample_rect_spherical(self, p, u, x, y, z, lx, ly):
        d = (self.centre - self.ex - self.ey)[None, :] - p
        x0, y0, zc = d @ x, d @ y, d @ z         # zc > 0: receiver on the emitting side
        z0 = -np.abs(zc)
        x1, y1 = x0 + lx, y0 + ly
        z2 = z0 * z0
        rx0, rx1 = np.sqrt(z2 + x0 * x0), np.sqrt(z2 + x1 * x1)
        ry0, ry1 = np.sqrt(z2 + y0 * y0), np.sqrt(z2 + y1 * y1)
        with np.errstate(divide="ignore", invalid="ignore"):
            g0 = np.arccos(np.clip(y0 * x1 / (ry0 * rx1), -1, 1))
            g1 = np.arccos(np.clip(-x1 * y1 / (rx1 * ry1), -1, 1))
            g2 = np.arccos(np.clip(x0 * y1 / (ry1 * rx0), -1, 1))
            g3 = np.arccos(np.clip(-x0 * y0 / (rx0 * ry0), -1, 1))
            b0, b1 = -y0 / ry0, y1 / ry1
        k = 2.0 * np.pi - g2 - g3
        solid = g0 + g1 - k
        use = (zc > 1e-9 * max(lx, ly)) & (solid > 1e-3) & np.isfinite(solid)
        if use.all():
            out = LightSample(np.empty_like(p), np.empty(len(p)), np.empty((len(p), 3)))
        else:
            rest = np.nonzero(~use)[0]
            area = self._sample_area(p[rest], u[rest])
            out = LightSample(np.empty_like(p), np.empty(len(p)), np.empty((len(p), 3)))
            out.wi[rest], out.dist[rest], out.value[rest] = area.wi, area.dist, area.value
        i = np.nonzero(use)[0]
        if not len(i):
            return out
        x0, y0, z0, x1, y1 = x0[i], y0[i], z0[i], x1[i], y1[i]
        b0, b1, k, S = b0[i], b1[i], k[i], solid[i]
        au = u[i, 0] * S + k
        sin_au = np.sin(au)
        fu = (np.cos(au) * b0 - b1) / np.where(np.abs(sin_au) > 1e-12, sin_au, 1e-12)
        cu = np.clip(np.sign(fu) / np.sqrt(fu * fu + b0 * b0), -1.0, 1.0)
        xu = np.clip(-(cu * z0) / np.sqrt(np.maximum(1.0 - cu * cu, 1e-300)), x0, x1)
        dd2 = xu * xu + z0 * z0
        h0 = y0 / np.sqrt(dd2 + y0 * y0)
        h1 = y1 / np.sqrt(dd2 + y1 * y1)
        hv = h0 + u[i, 1] * (h1 - h0)
        hv2 = hv * hv
        yv = np.where(hv2 < 1.0 - 1e-12, hv * np.sqrt(dd2) / np.sqrt(np.maximum(1.0 - hv2, 1e-300)), y1)
        local = np.stack([xu, yv, -z0], axis=1)                 # the rectangle lies at +|z0| along z
        dist = np.sqrt(xu * xu + yv * yv + z0 * z0)
        wi = (local / dist[:, None]) @ np.stack([x, y, z])
        out.wi[i] = wi
        out.dist[i] = dist
        out.value[i] = self._shape(-wi) * S[:, None]
        return out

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

    def sample(self, p, u):
        n = len(p)
        half = min(self.angle / 2.0, np.pi)
        if half <= 0:
            wi = np.broadcast_to(self.direction, (n, 3)).copy()
            value = np.broadcast_to(self.radiance, (n, 3)).copy()
        else:
            one_minus_cos = 1.0 - np.cos(half)
            wi = sampling.uniform_cone(u, np.broadcast_to(self.direction, (n, 3)), 1.0 - one_minus_cos)
            value = np.broadcast_to(self.radiance * 2.0 * np.pi * one_minus_cos, (n, 3)).copy()
        return LightSample(wi, np.full(n, np.inf), value)


@dataclass
class DomeLight(Light):
    """Radiance from infinitely far away, seen by rays that escape the scene.  `texture` is a
    lat-long (H, W, 3) image or None; `to_dome` rotates world directions into the dome's
    Y-up frame (latitude +pi/2 = +Y, longitude 0 = +Z, longitude +pi/2 = +X)."""
    texture: np.ndarray | None = None
    to_dome: np.ndarray = field(default_factory=lambda: np.eye(3))
    kind = "dome"

    def sample(self, p, u):  # not sampled: reached by escaping rays only
        raise NotImplementedError

    def mean_radiance(self) -> np.ndarray:
        if self.texture is None:
            return self.radiance.copy()
        h, w, _ = self.texture.shape
        lat = np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi
        wts = np.cos(lat)[:, None]
        return self.radiance * (self.texture * wts[:, :, None]).sum(axis=(0, 1)) / (wts.sum() * w)

    def radiance_along(self, d: np.ndarray) -> np.ndarray:
        """(N, 3) radiance arriving from world directions d (unit)."""
        if self.texture is None:
            return np.broadcast_to(self.radiance, d.shape).copy()
        local = d @ self.to_dome.T
        lon = np.arctan2(local[:, 0], local[:, 2])
        lat = np.arcsin(np.clip(local[:, 1], -1.0, 1.0))
        h, w, _ = self.texture.shape
        x = np.clip(((np.pi - lon) / (2 * np.pi) * w).astype(np.int64), 0, w - 1)
        y = np.clip(((np.pi / 2 - lat) / np.pi * h).astype(np.int64), 0, h - 1)
        return self.texture[y, x] * self.radiance[None, :]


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
    value = intensity * 2.0 ** exposure * color * float(light.GetDiffuseAttr().Get(time))  # diffuse multiplier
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
    axis = -ax[2] / max(np.linalg.norm(ax[2]), 1e-300)           # primary axis: local -Z
    L = base_radiance(prim, time)
    norm = _normalize(prim, time)
    link = _link(prim)
    shaping = _shaping(prim, time, axis)
    if prim.IsA(UsdLux.SphereLight):
        sl = UsdLux.SphereLight(prim)
        r = float(sl.GetRadiusAttr().Get(time)) * float(np.mean(np.linalg.norm(ax, axis=1)))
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
            w, h = float(rl.GetWidthAttr().Get(time)), float(rl.GetHeightAttr().Get(time))
            light = AreaLight(path, L, shaping, link, centre=centre, ex=ax[0] * w / 2, ey=ax[1] * h / 2,
                              ez=ax[2], shape="rect")
        elif prim.IsA(UsdLux.DiskLight):
            r = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(time))
            light = AreaLight(path, L, shaping, link, centre=centre, ex=ax[0] * r, ey=ax[1] * r,
                              ez=ax[2], shape="disk")
        else:
            cl = UsdLux.CylinderLight(prim)
            length, r = float(cl.GetLengthAttr().Get(time)), float(cl.GetRadiusAttr().Get(time))
            light = AreaLight(path, L, shaping, link, centre=centre, ex=ax[0] * length / 2, ey=ax[1] * r,
                              ez=ax[2] * r, shape="cylinder")
        if light.area <= 0 or not np.isfinite(light.area):
            return None
        if light.shape != "cylinder" and np.dot(np.cross(light.ex, light.ey), light.ez) < 0:
            light.ey = -light.ey        # mirrored transform: same shape, emitting side stays local -Z
        if norm:
            light.radiance = light.radiance / light.area
        return light
    if prim.IsA(UsdLux.DistantLight):
        angle = float(np.radians(np.clip(UsdLux.DistantLight(prim).GetAngleAttr().Get(time), 0.0, 360.0)))
        half = min(angle / 2.0, np.pi)
        if norm and half > 0:
            s2 = np.sin(half) ** 2
            L = L / ((s2 if half <= np.pi / 2 else 2.0 - s2) * np.pi)
        direction = ax[2] / np.linalg.norm(ax[2])                  # light travels along -Z
        return DistantLight(path, L, None, link, direction=direction, angle=angle)
    if prim.IsA(UsdLux.DomeLight) or prim.GetTypeName() == "DomeLight_1":
        tex_attr = prim.GetAttribute("inputs:texture:file")
        texture = None
        if tex_attr and tex_attr.Get(time) and tex_attr.Get(time).path:
            texture = load_texture(tex_attr, path)
        rot = ax / np.linalg.norm(ax, axis=1, keepdims=True)      # rows: dome axes in world
        to_dome = rot                                             # world dir d -> local: d @ rot.T
        pole = prim.GetAttribute("poleAxis").Get() if prim.GetTypeName() == "DomeLight_1" else "Y"
        if pole == "scene":
            pole = str(UsdGeom.GetStageUpAxis(prim.GetStage()))
        if pole == "Z":  # Y-up lat-long frame from a Z-up one: (x, y, z) -> (x, z, -y)
            to_dome = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]) @ rot
        return DomeLight(path, L, None, link, texture=texture, to_dome=to_dome)
    return None
