"""The DistantLight: a distant disk of light (the sun), a delta light at angle 0."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.lights.light import Light, LightSample
from usdlightvol.numeric import sampling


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
