"""Rays against UsdLux area lights (which are not scene geometry).

Lights neither occlude nor reflect and rays pass through them, so a ray segment sees every
light it crosses before the surface it hits.  Each hittable light (sphere, rect, disk,
cylinder) gets a proxy in a separate Embree scene that encloses it (the rect itself, the
disk's square, a box around a sphere or a cylinder); a ray walks through the proxy faces it
meets (closest hit, step past, repeat, at most MAX_FACES) and at each face asks the light's
exact analytic test (LightSet.hit, float64).  Each light is reported at most once per ray.
"""

from __future__ import annotations

import numpy as np
from embreex import mesh_construction, rtcore_scene

from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.sampler import LightSet
from usdlightvol.lights.sphere import SphereLight

MAX_FACES = 32
ANALYTIC_MAX = 4  # up to this many hittable lights: test every ray against each one directly
_BOX = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float64)
_BOX_TRIS = np.array(
    [
        [0, 2, 3],
        [0, 3, 1],
        [4, 5, 7],
        [4, 7, 6],
        [0, 1, 5],
        [0, 5, 4],
        [2, 6, 7],
        [2, 7, 3],
        [0, 4, 6],
        [0, 6, 2],
        [1, 3, 7],
        [1, 7, 5],
    ],
    np.int64,
)


class LightHits:
    """Proxies of the hittable, finite lights of `lightset` (indices into it)."""

    def __init__(self, lightset: LightSet):
        self.lightset = lightset
        verts, tris, owner = [], [], []
        nv = 0
        for i, light in enumerate(lightset.lights):
            if isinstance(light, SphereLight):
                v = light.centre + _BOX * light.radius * 1.001
                t = _BOX_TRIS
            elif isinstance(light, AreaLight) and light.shape in ("rect", "disk"):
                s = 1.001
                corners = ((-1, -1), (1, -1), (1, 1), (-1, 1))
                v = np.array([light.centre + s * (a * light.ex + b * light.ey) for a, b in corners])
                t = np.array([[0, 1, 2], [0, 2, 3]])
            elif isinstance(light, AreaLight):
                v = light.centre + 1.001 * (_BOX[:, :1] * light.ex + _BOX[:, 1:2] * light.ey + _BOX[:, 2:3] * light.ez)
                t = _BOX_TRIS
            else:
                continue
            verts.append(v)
            tris.append(t + nv)
            owner.append(np.full(len(t), i))
            nv += len(v)
        self.empty = not verts
        self.ids = np.array(sorted(set(np.concatenate(owner).tolist())) if verts else [], np.int64)
        if self.empty:
            return
        self.vertices = np.concatenate(verts)
        self.owner = np.concatenate(owner)
        self.scale = float(np.abs(self.vertices).max()) + 1.0
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = mesh_construction.TriangleMesh(
            self._scene, self.vertices.astype(np.float32), np.concatenate(tris).astype(np.int32)
        )

    def along(self, o: np.ndarray, d: np.ndarray, tmax: np.ndarray):
        """Every light hit on o + t d, 0 < t < tmax: (ray index, light index, t, radiance)."""
        if self.empty or not len(o):
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0), np.zeros((0, 3))
        if len(self.ids) <= ANALYTIC_MAX:
            return self._analytic(o, d, tmax)
        rays, lids = [], []
        todo = np.arange(len(o))
        start = np.zeros(len(o))
        for _ in range(MAX_FACES):
            if not len(todo):
                break
            oo = o[todo] + d[todo] * start[todo][:, None]
            res = self._scene.run(oo.astype(np.float32), d[todo].astype(np.float32), output=True)
            prim = res["primID"].astype(np.int64)
            t = start[todo] + np.where(prim >= 0, res["tfar"].astype(np.float64), np.inf)
            ok = (prim >= 0) & (t < tmax[todo])
            todo, t, prim = todo[ok], t[ok], prim[ok]
            rays.append(todo)
            lids.append(self.owner[prim])
            start[todo] = t + 1e-6 * (t + self.scale)  # past the face (float32 safe)
        if not rays:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0), np.zeros((0, 3))
        ray = np.concatenate(rays)
        lid = np.concatenate(lids)
        key = np.unique(ray * len(self.lightset) + lid)
        ray, lid = key // len(self.lightset), key % len(self.lightset)
        t, rad = self.lightset.hit(lid, o[ray], d[ray])
        ok = np.isfinite(t) & (t < tmax[ray]) & np.any(rad > 0, axis=1)
        return ray[ok], lid[ok], t[ok], rad[ok]

    def _analytic(self, o, d, tmax):
        """`along` for a few lights: every ray against each light's exact test (no proxies)."""
        rays, lids, ts, rads = [], [], [], []
        for li in self.ids:
            t, rad = self.lightset.lights[li].hit(o, d)
            ray = np.nonzero(np.isfinite(t) & (t < tmax))[0]
            ray = ray[np.any(rad[ray] > 0, axis=1)]
            rays.append(ray)
            lids.append(np.full(len(ray), li, np.int64))
            ts.append(t[ray])
            rads.append(rad[ray])
        return np.concatenate(rays), np.concatenate(lids), np.concatenate(ts), np.concatenate(rads)
