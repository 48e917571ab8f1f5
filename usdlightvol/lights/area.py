"""The AreaLight: UsdLux RectLight, DiskLight and CylinderLight, one class with a `shape`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.lights.light import Light, LightSample
from usdlightvol.numeric import kernels, sampling
from usdlightvol.options import SPHERICAL_RECT_MIN_SOLID_ANGLE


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
    texture_averaged: bool = False  # a RectLight texture, read as its mean colour (usdlux.read_light)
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


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)
