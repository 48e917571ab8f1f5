"""The SphereLight (emitting outward from a sphere), and the ray-sphere test the light sampler
also gathers many sphere lights with."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.lights.light import Light, LightSample
from usdlightvol.numeric import kernels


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


def sphere_hit(o, d, centre, radius):
    """Distance to the first (outside) intersection of rays with spheres; inf if none or if
    the origin is inside (the surface emits outward only)."""
    oc = o - centre
    b = np.einsum("ij,ij->i", oc, d)
    c = np.einsum("ij,ij->i", oc, oc) - radius**2
    disc = b * b - c
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    return np.where((c > 0) & (disc >= 0) & (t > 0), t, np.inf)
