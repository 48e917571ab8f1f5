"""Emissive triangles as lights: one light per emissive mesh prim.

Built from the Scene's arrays (vertices, triangles, per-triangle emitted radiance `emission`,
double_sided, prim_of).  A triangle is picked with probability proportional to its power
(area x radiance summed over RGB, x2 when double-sided), a point uniformly on it; the pdf is
converted from area to solid angle, pdf = P(tri) / area * d^2 / |cos theta_light|.  A
one-sided triangle emits from its front (counter-clockwise) side only.  Textured emission:
the pick probabilities use the per-triangle mean the scene reader stores, the radiance of a
sample is the texel value at the sampled point (`emission_at`, Scene.emission_at).

The light interface is lights.Light's; a ray finds these emitters through Embree (they are
geometry), so the integrator asks `pdf_hit` for the MIS weight of a hit instead of `pdf`.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.lights.light import Light, LightSample
from usdlightvol.numeric import sampling


class EmissiveMesh(Light):
    """The emissive triangles `tris` (indices into the scene's triangle arrays) of one prim."""

    kind = "emitter"
    hittable = True

    def __init__(
        self,
        path: str,
        tris: np.ndarray,
        vertices: np.ndarray,
        triangles: np.ndarray,
        emission: np.ndarray,
        double_sided: np.ndarray,
        emission_at=None,
    ):
        super().__init__(path, np.asarray(emission[tris], np.float64).max(axis=0), None, None)
        self.tris = np.sort(np.asarray(tris, np.int64))
        v = vertices[triangles[self.tris]]
        self.v0, self.e1, self.e2 = v[:, 0], v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        cross = np.cross(self.e1, self.e2)
        self.areas = 0.5 * np.linalg.norm(cross, axis=1)
        self.normals = cross / np.maximum(2.0 * self.areas, 1e-300)[:, None]
        self.two = np.asarray(double_sided[self.tris], bool)
        self.le = np.asarray(emission[self.tris], np.float64)
        self.emission_at = emission_at  # (tri, b1, b2) -> (N, 3) radiance, or None: le
        watts = self.le.sum(axis=1) * self.areas * np.pi * np.where(self.two, 2.0, 1.0)
        self.dist = sampling.Distribution1D(watts)
        self._power = (self.le * (self.areas * np.pi * np.where(self.two, 2.0, 1.0))[:, None]).sum(axis=0)
        centroids = self.v0 + (self.e1 + self.e2) / 3.0
        w = watts / max(watts.sum(), 1e-300)
        self.centre = (centroids * w[:, None]).sum(axis=0) if watts.sum() > 0 else centroids.mean(axis=0)
        corners = np.concatenate([self.v0, self.v0 + self.e1, self.v0 + self.e2])
        self.radius = float(np.linalg.norm(corners - self.centre, axis=1).max())

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        i, pmf, rem = self.dist.sample(u[:, 0])
        su = np.sqrt(rem)  # uniform barycentrics
        b1, b2 = 1.0 - su, u[:, 1] * su
        q = self.v0[i] + b1[:, None] * self.e1[i] + b2[:, None] * self.e2[i]
        d = q - p
        dist = np.linalg.norm(d, axis=1)
        wi = d / np.maximum(dist, 1e-300)[:, None]
        cos_l = -np.einsum("ij,ij->i", wi, self.normals[i])
        cos_l = np.where(self.two[i], np.abs(cos_l), cos_l)
        ok = (cos_l > 0) & (dist > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            pdf = np.where(ok, pmf / self.areas[i] * dist * dist / np.where(ok, cos_l, 1.0), 0.0)
            le = self.le[i] if self.emission_at is None else self.emission_at(self.tris[i], b1, b2)
            value = np.where(ok[:, None], le / np.where(ok, pdf, 1.0)[:, None], 0.0)
        return LightSample(wi, dist, value, pdf)

    def pdf_hit(self, tri: np.ndarray, t: np.ndarray, d: np.ndarray) -> np.ndarray:
        """(N,) solid-angle pdf of `sample` for rays along d that hit scene triangle tri at
        distance t (0 for triangles not of this light)."""
        j = np.minimum(np.searchsorted(self.tris, tri), len(self.tris) - 1)  # tris is sorted
        ok = self.tris[j] == tri
        jj = np.where(ok, j, 0)
        cos_l = np.abs(np.einsum("ij,ij->i", d, self.normals[jj]))
        with np.errstate(divide="ignore", invalid="ignore"):
            area_pdf = self.dist.pmf[jj] / self.areas[jj]
            return np.where(ok & (cos_l > 0), area_pdf * t * t / np.where(cos_l > 0, cos_l, 1.0), 0.0)

    def pdf(self, p, wi):
        raise NotImplementedError("emissive triangles are found by tracing: use pdf_hit")

    def power(self) -> np.ndarray:
        return self._power.copy()

    def bounds(self):
        return self.centre.copy(), self.radius


def emissive_lights(scene) -> list[EmissiveMesh]:
    """One EmissiveMesh per prim with emitting triangles (emission > 0 in some channel)."""
    if not len(scene.triangles):
        return []
    emitting = np.nonzero(np.any(scene.emission > 0, axis=1))[0]
    if not len(emitting):
        return []
    out = []
    prims = scene.prim_of[emitting]
    for pid in np.unique(prims):
        tris = emitting[prims == pid]
        textured = getattr(scene, "surface", None) is not None and scene.surface.any_textured
        out.append(
            EmissiveMesh(
                scene.prim_paths[pid],
                tris,
                scene.vertices,
                scene.triangles,
                scene.emission,
                scene.double_sided,
                scene.emission_at if textured else None,
            )
        )
    return out
