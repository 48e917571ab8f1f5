"""The DomeLight, and its texture as a map of directions, importance-sampled (DomeMap).

Directions are in the dome's own frame (Y up; see DomeLight for world -> dome).  Image
coordinates (u, v) lie in [0, 1)^2, u to the right, v down from the top row.  Layouts
(UsdLux `inputs:texture:format`):

- latlong: longitude = pi - 2 pi u (0 at +Z, +pi/2 at +X), latitude = pi/2 - pi v (+Y at the top).
  Jacobian d(omega)/d(u v) = 2 pi^2 sin(theta), theta the angle from +Y.
- angular: the disk inscribed in the image, centre = +Z, right = +X, up = +Y; the angle from
  +Z grows linearly with the radius, r = 1 is -Z.  Jacobian 4 pi sin(pi r) / r.
- mirroredBall: the same disk as an orthographic view (looking down -Z) of a mirror sphere:
  the centre reflects +Z, the rim -Z, r = sin(angle from +Z / 2).  Jacobian 16 (constant).
- automatic: the file's own OpenEXR `envmap` header (OpenImageIO reports it as `textureformat`
  "LatLong Environment" / "CubeFace Environment"; cube is not supported), else latlong, the layout renderers assume.  cubeMapVerticalCross and unknown tokens: BakeError.

Sampling: a texel is picked with probability proportional to (texel . colour) x Jacobian at its
centre (sampling.Distribution2D), a point uniformly in it; the solid-angle pdf is the texel's
density over the exact Jacobian at that point, so `sample` and `pdf` agree exactly.  For the
two disk layouts the part of a rim texel outside the disk maps to no direction: such samples
are returned invalid (pdf 0), and pdf integrates over the sphere to 1 minus that fraction
(about 1/width).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.errors import BakeError
from usdlightvol.lights.light import Light, LightSample
from usdlightvol.numeric import sampling

FORMATS = ("latlong", "angular", "mirroredBall")


def resolve_format(token: str, path: str, owner: str) -> str:
    """The layout for UsdLux `inputs:texture:format` token (see the module doc)."""
    token = str(token or "automatic")
    if token in FORMATS:
        return token
    if token != "automatic":
        raise BakeError(
            f"{owner}: inputs:texture:format '{token}' is not supported (use latlong, mirroredBall or angular)"
        )
    envmap = ""
    try:
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(path)
        if inp is not None:
            spec = inp.spec()
            envmap = str(spec.getattribute("textureformat") or spec.getattribute("envmap") or "").lower()
            inp.close()
    except Exception:  # noqa: BLE001  (a header we cannot read says nothing about the layout)
        envmap = ""
    if envmap.startswith("cube"):
        raise BakeError(
            f"{owner}: {path} is a cube map (envmap header); only latlong, mirroredBall and angular domes are supported"
        )
    return "latlong"


class DomeMap:
    """An (H, W, 3) image over the sphere in one layout, weighted by the RGB `colour` it is
    multiplied with for the importance distribution."""

    def __init__(self, image: np.ndarray, layout: str, colour: np.ndarray):
        if layout not in FORMATS:
            raise ValueError(layout)
        self.image = np.asarray(image, np.float64)
        self.layout = layout
        h, w, _ = self.image.shape
        self.h, self.w = h, w
        uc = (np.arange(w) + 0.5) / w
        vc = (np.arange(h) + 0.5) / h
        uv = np.stack(np.meshgrid(uc, vc), axis=-1).reshape(-1, 2)
        jac = self.jacobian(uv).reshape(h, w)
        weight = np.clip(self.image @ np.abs(np.asarray(colour, np.float64)), 0.0, None) * jac
        self.empty = not np.any(weight > 0)
        self.dist = sampling.Distribution2D(weight if not self.empty else jac)
        # mean radiance over the sphere (per unit colour): sum texel * J * du dv / 4 pi, with a
        # lat-long row's Jacobian averaged exactly over the row (its true solid angle), not
        # taken at the row's centre
        mean_jac = jac.reshape(h, w)
        if layout == "latlong":
            edges = np.cos(np.pi * np.arange(h + 1) / h)
            mean_jac = np.repeat((2.0 * np.pi * h * (edges[:-1] - edges[1:]))[:, None], w, axis=1)
        self.mean = (self.image * mean_jac[..., None]).sum(axis=(0, 1)) / (h * w) / (4.0 * np.pi)

    # -- the layout's map ---------------------------------------------------------------------
    def jacobian(self, uv: np.ndarray) -> np.ndarray:
        """(N,) d(omega) / d(u v) at image points (0 outside the disk layouts' disk)."""
        if self.layout == "latlong":
            return 2.0 * np.pi**2 * np.sin(np.pi * uv[:, 1])
        r = np.hypot(2.0 * uv[:, 0] - 1.0, 1.0 - 2.0 * uv[:, 1])
        if self.layout == "angular":
            with np.errstate(invalid="ignore", divide="ignore"):
                j = np.where(r > 1e-9, 4.0 * np.pi * np.sin(np.pi * r) / r, 4.0 * np.pi**2)
        else:
            j = np.full(len(r), 16.0)
        return np.where(r <= 1.0, j, 0.0)

    def directions(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dome-frame unit directions of image points, and (N,) bool valid (inside the disk)."""
        if self.layout == "latlong":
            lon = np.pi - 2.0 * np.pi * uv[:, 0]
            lat = np.pi / 2 - np.pi * uv[:, 1]
            c = np.cos(lat)
            return np.stack([c * np.sin(lon), np.sin(lat), c * np.cos(lon)], axis=1), np.ones(len(uv), bool)
        x, y = 2.0 * uv[:, 0] - 1.0, 1.0 - 2.0 * uv[:, 1]
        r = np.hypot(x, y)
        safe = np.where(r > 0, r, 1.0)
        if self.layout == "angular":
            theta = np.pi * r
            s, z = np.sin(theta), np.cos(theta)
        else:
            nz = np.sqrt(np.maximum(1.0 - r * r, 0.0))
            s, z = 2.0 * nz * r, 2.0 * nz * nz - 1.0
        d = np.stack([s * x / safe, s * y / safe, z], axis=1)
        d = np.where((r > 0)[:, None], d, np.array([0.0, 0.0, 1.0]))
        return d, r <= 1.0

    def image_coords(self, d: np.ndarray) -> np.ndarray:
        """(N, 2) image points of dome-frame unit directions."""
        if self.layout == "latlong":
            lon = np.arctan2(d[:, 0], d[:, 2])
            lat = np.arcsin(np.clip(d[:, 1], -1.0, 1.0))
            return np.stack([(np.pi - lon) / (2 * np.pi), (np.pi / 2 - lat) / np.pi], axis=1)
        rho = np.hypot(d[:, 0], d[:, 1])
        angle = np.arccos(np.clip(d[:, 2], -1.0, 1.0))
        r = angle / np.pi if self.layout == "angular" else np.sin(angle / 2.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            k = np.where(rho > 0, r / rho, 0.0)
        x = np.where(rho > 0, d[:, 0] * k, np.where(d[:, 2] < 0, 1.0, 0.0))  # -Z: a point on the rim
        y = d[:, 1] * k
        return np.stack([(x + 1.0) / 2.0, (1.0 - y) / 2.0], axis=1)

    # -- radiance and sampling ----------------------------------------------------------------
    def lookup(self, d: np.ndarray) -> np.ndarray:
        """(N, 3) texel values (nearest) along dome-frame directions."""
        uv = self.image_coords(d)
        x = np.clip((uv[:, 0] * self.w).astype(np.int64), 0, self.w - 1)
        y = np.clip((uv[:, 1] * self.h).astype(np.int64), 0, self.h - 1)
        return self.image[y, x]

    def sample(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dome-frame directions and their solid-angle pdf (0: invalid sample)."""
        uv, dens = self.dist.sample(u)
        d, ok = self.directions(uv)
        jac = self.jacobian(uv)
        with np.errstate(invalid="ignore", divide="ignore"):
            pdf = np.where(ok & (jac > 0), dens / np.where(jac > 0, jac, 1.0), 0.0)
        return d, pdf

    def pdf(self, d: np.ndarray) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` for dome-frame directions."""
        uv = self.image_coords(d)
        jac = self.jacobian(uv)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(jac > 0, self.dist.pdf(uv) / np.where(jac > 0, jac, 1.0), 0.0)


@dataclass
class DomeLight(Light):
    """Radiance from infinitely far away, seen by rays that escape the scene and
    importance-sampled over its texture (DomeMap; uniform over the sphere without one).
    `texture` is an (H, W, 3) image in `layout` (FORMATS) or None; `to_dome` rotates world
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
