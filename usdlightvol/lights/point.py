"""The PointLight (a SphereLight with treatAsPoint or radius 0: a delta light), and its
geometry as an array function the light sampler also gathers many point lights with."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.lights.light import Light, LightSample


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


def point_geometry(p, position, min_distance):
    """(wi, dist, 1 / max(dist, min_distance)^2) toward point lights at `position`."""
    d = position - p
    dist = np.linalg.norm(d, axis=1)
    wi = np.where(dist[:, None] > 0, d / np.maximum(dist, 1e-300)[:, None], np.array([0.0, 0.0, 1.0]))
    r = np.maximum(dist, np.maximum(min_distance, 1e-300))
    return wi, dist, 1.0 / (r * r)
