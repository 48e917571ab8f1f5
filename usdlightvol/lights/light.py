"""The one light interface, what its samples are, and UsdLux ShapingAPI.

The interface (pbrt-v4's Light, vectorised over points), which every emitter implements: the
UsdLux families (point.py, sphere.py, area.py, distant.py, dome.py; read from prims by usdlux.py)
and the emissive meshes (emitters.py):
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

Radiance is in nits (how UsdLux inputs become it: usdlux.py).  UsdLux lights are not geometry:
they neither occlude nor reflect, and rays pass through them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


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
    radiance: np.ndarray  # (3,) emitted radiance, nits (see usdlux.py)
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
