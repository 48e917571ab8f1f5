"""Many lights: pick one light per vertex with a spatially varying probability.

`LightSet` batches the one light interface (lights.Light) over a list of lights: each point
brings its own light index.  Sphere and point lights without shaping are evaluated together
as arrays (a thousand lamps cost what one does); other lights one by one over the indices
that name them.

`LightSampler` picks one light per point from a light BVH evaluated at that very point (see
the class); at surface points (a receiver normal given) of a scene with CELL_TABLE_MIN_LIGHTS
to CELL_TABLE_MAX_LIGHTS lights it picks from `CellTables` instead: every light's importance
at the point's cell of a grid and its normal's bin, which follows the lights' actual spread
far better than the tree's conservative bounds of large nodes.  `sample(p, u)` returns the
index and its probability (pmf; 0 when no light is to be sampled there); `pmf(p, index)` the
probability of a given index, so MIS and the estimator divide by the probability actually
used.  `table(points, lightset)` gives the probes' exhaustive PickTable.  The estimator stays unbiased as long as
every light that can reach p has a non-zero probability there: importances are never 0
except behind a one-sided planar emitter, which lights nothing there.
"""

from __future__ import annotations

import threading

import numpy as np

from usdlightvol.lights.light import Light, LightSample
from usdlightvol.lights.point import PointLight, point_geometry
from usdlightvol.lights.sphere import SphereLight, sphere_hit
from usdlightvol.numeric import kernels, sampling

_NONE = np.zeros((0, 3))  # kernels: no receiver normals (a probe)
# Surface points pick from per-cell tables (CellTables) when there are at least MIN and at most
# MAX lights to sample (a table row holds every light; with fewer the tree's leaves are close to
# exact already); cells are CELL_FRACTION of the typical distance
# from the lights to the surfaces around them, and at least CELL_MIN_FRACTION of the lights'
# extent (which bounds the tables' cost: cells x lights per batch; surface_cell_size); the
# receiver's cosine is CELL_AXIS_SHARE that about its normal bin's axis and the rest a bound
# over the bin's cone of normals; a light's table weight is at least CELL_EPS of its weight
# without the cosine terms (never 0 unless it is a one-sided planar emitter behind the whole
# cell).
CELL_TABLE_MIN_LIGHTS = 16
CELL_TABLE_MAX_LIGHTS = 2048
CELL_FRACTION = 0.125
CELL_MIN_FRACTION = 1.0 / 32
CELL_EPS = 1e-3
CELL_AXIS_SHARE = 0.75
# PickTable.pmf of a light sampled alone at a probe: finite, so that times a direction pdf of 0
# it is 0 (not NaN), and so large that times any positive pdf the power heuristic gives 0
ALONE_PMF = 1e200
CELL_CACHE_BYTES = 128 << 20  # CellTables' rows kept, at most
CELL_RANGE = 1 << 18  # cells per axis each side of the origin (19 bits a coordinate in the key)
_DIRS = np.array(
    [
        [x, y, z]
        for x in (-1, 0, 1)
        for y in (-1, 0, 1)
        for z in (-1, 0, 1)
        if (x, y, z) != (0, 0, 0) and (abs(x) + abs(y) + abs(z)) in (1, 3)
    ],
    np.float64,
)
_DIRS /= np.linalg.norm(_DIRS, axis=1)[:, None]  # the 6 axes and 8 diagonals


class LightSet:
    """Vectorised sample / pdf / hit over per-point light indices."""

    def __init__(self, lights: list[Light]):
        self.lights = list(lights)
        n = len(self.lights)
        self.delta = np.array([bool(light.delta) for light in self.lights], bool)
        self.hittable = np.array([bool(light.hittable) for light in self.lights], bool)
        self.radiance = np.array([light.radiance for light in self.lights], np.float64).reshape(n, 3)
        self.centre = np.zeros((n, 3))
        self.size = np.zeros(n)
        self.pack = np.zeros(n, np.int8)  # 1: plain sphere, 2: plain point, 0: one by one
        for i, light in enumerate(self.lights):
            if type(light) is SphereLight and light.shaping is None:
                self.pack[i], self.centre[i], self.size[i] = 1, light.centre, light.radius
            elif type(light) is PointLight and light.shaping is None:
                self.pack[i], self.centre[i], self.size[i] = 2, light.position, light.min_distance
        self.all_spheres = bool(n) and bool(np.all(self.pack == 1))

    def __len__(self) -> int:
        return len(self.lights)

    def _groups(self, idx: np.ndarray):
        """(kind, rows, light index or None) groups of the points."""
        if len(self.lights) == 1:
            yield int(self.pack[0]), np.arange(len(idx)), (0 if self.pack[0] == 0 else None)
            return
        kinds = self.pack[idx]
        for k in (1, 2):
            rows = np.nonzero(kinds == k)[0]
            if len(rows):
                yield k, rows, None
        rows0 = np.nonzero(kinds == 0)[0]
        if len(rows0):
            order = rows0[np.argsort(idx[rows0], kind="stable")]
            ids, starts = np.unique(idx[order], return_index=True)
            for j, (li, s) in enumerate(zip(ids, starts)):
                e = starts[j + 1] if j + 1 < len(starts) else len(order)
                yield 0, order[s:e], int(li)

    def sample(self, idx: np.ndarray, p: np.ndarray, u: np.ndarray) -> LightSample:
        n = len(p)
        if len(self.lights) == 1 and self.pack[0] == 0:  # one light: no gathering
            return self.lights[0].sample(p, u)
        if self.all_spheres:
            return LightSample(
                *kernels.sphere_sample_lights(p, np.ascontiguousarray(u), idx, self.centre, self.size, self.radiance)
            )
        out_pdf = np.zeros(n)
        out = LightSample(np.zeros((n, 3)), np.zeros(n), np.zeros((n, 3)), out_pdf)
        for kind, rows, li in self._groups(idx):
            li_rows = idx[rows]
            if kind == 1:
                wi, dist, solid = kernels.sphere_sample(
                    p[rows], np.ascontiguousarray(u[rows]), self.centre[li_rows], self.size[li_rows]
                )
                with np.errstate(divide="ignore"):
                    pdf = np.where(solid > 0, 1.0 / np.where(solid > 0, solid, 1.0), 0.0)
                value = self.radiance[li_rows] * solid[:, None]
            elif kind == 2:
                wi, dist, inv_r2 = point_geometry(p[rows], self.centre[li_rows], self.size[li_rows])
                value, pdf = self.radiance[li_rows] * inv_r2[:, None], np.full(len(rows), np.inf)
            else:
                s = self.lights[li].sample(p[rows], u[rows])
                wi, dist, value, pdf = s.wi, s.dist, s.value, s.pdf
            out.wi[rows], out.dist[rows], out.value[rows], out_pdf[rows] = wi, dist, value, pdf
        return out

    def pdf(self, idx: np.ndarray, p: np.ndarray, wi: np.ndarray) -> np.ndarray:
        """(N,) solid-angle pdf of light idx's sampling from p toward wi (emitters: see pdf_hit)."""
        if len(self.lights) == 1 and self.pack[0] == 0:
            return self.lights[0].pdf(p, wi)
        out = np.zeros(len(p))
        for kind, rows, li in self._groups(idx):
            if kind == 1:
                out[rows] = kernels.sphere_pdf(p[rows], wi[rows], self.centre[idx[rows]], self.size[idx[rows]])
            elif kind == 2:
                out[rows] = np.inf
            else:
                out[rows] = self.lights[li].pdf(p[rows], wi[rows])
        return out

    def unoccluded(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What each light's own sampling delivers at points (V, 3) without occlusion, where
        that is known in closed form: (known (V, L) bool, value (V, L, 3), axis (V, L, 3)).
        value is E[LightSample.value / pdf] (radiance x solid angle for a plain sphere seen
        from outside, intensity / distance^2 for a plain point light) and axis the mean sampled
        direction weighted by it (((1 + cos t) / 2) toward the centre for a sphere's uniform
        cone of half-angle t; the direction itself for a point), so that value x (1, axis) is
        the exact unoccluded integral of L (1, w) dw the light adds.  Other lights: known False."""
        v, n = len(points), len(self.lights)
        known = np.zeros((v, n), bool)
        value = np.zeros((v, n, 3))
        axis = np.zeros((v, n, 3))
        for kind in (1, 2):
            ids = np.nonzero(self.pack == kind)[0]
            if not len(ids):
                continue
            d = self.centre[ids][None, :, :] - points[:, None, :]  # (V, I, 3)
            dist = np.linalg.norm(d, axis=2)
            safe = np.where(dist > 0, dist, 1.0)
            unit = d / safe[:, :, None]
            if kind == 1:
                r = self.size[ids][None, :]
                out = dist > r
                s2 = np.minimum((r / safe) ** 2, 1.0)
                omc = s2 / (1.0 + np.sqrt(1.0 - s2))  # 1 - cos t, stable
                solid = np.where(out, 2.0 * np.pi * omc, 0.0)
                value[:, ids] = self.radiance[ids][None, :, :] * solid[:, :, None]
                axis[:, ids] = unit * (1.0 - 0.5 * omc)[:, :, None]  # (1 + cos t) / 2
                known[:, ids] = out
            else:
                r = np.maximum(dist, np.maximum(self.size[ids][None, :], 1e-300))
                value[:, ids] = self.radiance[ids][None, :, :] / (r * r)[:, :, None]
                axis[:, ids] = np.where(dist[:, :, None] > 0, unit, np.array([0.0, 0.0, 1.0]))
                known[:, ids] = True
        return known, value, axis

    def hit(self, idx: np.ndarray, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, radiance) of rays against light idx (each ray its own light)."""
        t = np.full(len(o), np.inf)
        rad = np.zeros((len(o), 3))
        for kind, rows, li in self._groups(idx):
            if kind == 1:
                tt = sphere_hit(o[rows], d[rows], self.centre[idx[rows]], self.size[idx[rows]])
                t[rows], rad[rows] = tt, np.where(np.isfinite(tt)[:, None], self.radiance[idx[rows]], 0.0)
            elif kind == 0:
                t[rows], rad[rows] = self.lights[li].hit(o[rows], d[rows])
        return t, rad


class LightSampler:
    """A light BVH (pbrt-v4's BVHLightSampler idea), traversed for a batch of points at once.

    Leaves are the finite lights; an inner node stores the sum of its lights' weights
    W = flux x (1/4pi, or 1/pi for a one-sided planar emitter), its bounding sphere (centre,
    radius).  At a point p a node's importance is W / max(|p - centre|^2, radius^2) (an
    irradiance-like bound), a leaf's is its light's the same way, times 0 behind a one-sided
    rect or disk.  Traversal picks a child with probability proportional to importance and
    multiplies the pick probability; `pmf(p, light)` walks the light's root path the same way.
    Infinite lights (dome, distant) stand beside the tree, picked against the root by their
    irradiance.  Lights with light_sampled False have probability 0.  When both children of a
    node are 0 at p (all its lights face away) the walk picks nothing (pmf 0): the pmfs of a
    point then sum to less than 1, and that sample adds nothing, which is exact since those
    lights add nothing either."""

    def __init__(self, lights: list[Light], cell_size: float | None = None):
        """cell_size: the edge of CellTables' cells (stage units) for surface points, or None
        for the tree everywhere (surface_cell_size gives one for a scene)."""
        self.n = len(lights)
        sampled = np.array([bool(light.light_sampled) for light in lights], bool)
        # exactly one light to sample: always it (where it cannot reach, it adds 0 anyway)
        self.only = int(np.nonzero(sampled)[0][0]) if sampled.sum() == 1 else -1
        self.infinite = np.array([bool(light.infinite) for light in lights], bool) & sampled
        self.inf_ids = np.nonzero(self.infinite)[0]
        self.inf_weight = np.array(
            [
                float(np.mean(light.irradiance_bound(np.zeros((1, 3)), np.zeros(1))))
                for light in (lights[i] for i in self.inf_ids)
            ]
        )
        finite = np.nonzero(sampled & ~self.infinite)[0]
        centre, radius, weight = np.zeros((self.n, 3)), np.zeros(self.n), np.zeros(self.n)
        self.normal = np.zeros((self.n, 3))  # one-sided planar: emitting normal
        for i in finite:
            light = lights[i]
            c, r = light.bounds()
            centre[i], radius[i] = c, r
            planar = getattr(light, "shape", None) in ("rect", "disk")
            weight[i] = max(float(np.sum(light.power())), 0.0) / (np.pi if planar else 4.0 * np.pi)
            if planar:
                self.normal[i] = light.normal
        self.planar = np.any(self.normal != 0, axis=1)
        self.has_planar = bool(self.planar.any())
        # build: nodes in arrays; leaves have light >= 0
        nc: list[np.ndarray | None] = []
        nr: list[float] = []
        nw: list[float] = []
        left: list[int] = []
        right: list[int] = []
        leaf: list[int] = []
        self.leaf_node = np.full(self.n, -1, np.int64)

        def build(ids):
            k = len(nc)
            nc.append(None), nr.append(0.0), nw.append(0.0), left.append(-1), right.append(-1), leaf.append(-1)
            if len(ids) == 1:
                i = ids[0]
                nc[k], nr[k], nw[k], leaf[k] = centre[i], radius[i], weight[i], i
                self.leaf_node[i] = k
                return k
            pts = centre[ids]
            axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))
            order = ids[np.argsort(pts[:, axis], kind="stable")]
            half = len(order) // 2
            a, b = build(order[:half]), build(order[half:])
            lo_, hi_ = (centre[ids] - radius[ids, None]).min(axis=0), (centre[ids] + radius[ids, None]).max(axis=0)
            c = 0.5 * (lo_ + hi_)
            nc[k] = c
            nr[k] = float(np.max(np.linalg.norm(centre[ids] - c, axis=1) + radius[ids]))
            nw[k], left[k], right[k] = nw[a] + nw[b], a, b
            return k

        self.root = build(finite) if len(finite) else -1
        # lights in tree order (spatially coherent), then the rest: a PickTable's cdf runs in
        # this order, so stratified numbers pick spatially stratified lights
        leaves = [x for x in leaf if x >= 0]
        self.order = np.array(leaves + [i for i in range(self.n) if i not in set(leaves)], np.int64)
        self.node_centre = np.array(nc, np.float64).reshape(-1, 3)
        self.node_radius = np.array(nr, np.float64)
        self.node_weight = np.array(nw, np.float64)
        self.left, self.right = np.array(left, np.int64), np.array(right, np.int64)
        self.leaf = np.array(leaf, np.int64)
        # each leaf's root path: (node, went right?) per level
        parent = np.full(len(nc), -1, np.int64)
        inner = np.nonzero(self.left >= 0)[0]
        parent[self.left[inner]], parent[self.right[inner]] = inner, inner
        depth = 0
        paths = {}
        for i in finite:
            path, k = [], self.leaf_node[i]
            while parent[k] >= 0:
                path.append((parent[k], int(self.right[parent[k]] == k)))
                k = parent[k]
            paths[i] = path[::-1]
            depth = max(depth, len(path))
        self.path_node = np.full((self.n, max(depth, 1)), -1, np.int64)
        self.path_side = np.zeros((self.n, max(depth, 1)), np.int64)
        for i, path in paths.items():
            for lvl, (k, side) in enumerate(path):
                self.path_node[i, lvl], self.path_side[i, lvl] = k, side
        self.cells = None
        if (
            cell_size is not None
            and cell_size > 0
            and self.only < 0
            and len(finite) >= 2
            and CELL_TABLE_MIN_LIGHTS <= sampled.sum() <= CELL_TABLE_MAX_LIGHTS
        ):
            self.cells = CellTables(
                float(cell_size),
                centre,
                radius,
                weight,
                self.normal,
                self.planar,
                self.inf_ids,
                self.inf_weight,
                self.order,
            )

    def _arrays(self) -> tuple:
        """The tree as the arrays kernels.bvh_sample / bvh_pmf take."""
        return (
            self.root,
            self.node_centre,
            self.node_radius,
            self.node_weight,
            self.left,
            self.right,
            self.leaf,
            self.normal,
            self.planar & self.has_planar,
            self.inf_ids,
            self.inf_weight,
        )

    # -- importance ---------------------------------------------------------------------------
    def _node_importance(self, k: np.ndarray, p: np.ndarray, n: np.ndarray | None = None) -> np.ndarray:
        """Importance of nodes k at points p; with receiver normals n, times a bound of the
        cosine at the receiver over the node's bounding sphere (0: wholly below the horizon)."""
        r = self.node_radius[k]
        dv = self.node_centre[k] - p
        dist2 = np.einsum("ij,ij->i", dv, dv)
        imp = self.node_weight[k] / np.maximum(dist2, np.maximum(r * r, 1e-12))
        if n is not None:
            dist = np.sqrt(dist2)
            with np.errstate(invalid="ignore", divide="ignore"):
                cos_t = np.clip(np.einsum("ij,ij->i", dv, n) / dist, -1.0, 1.0)
                sin_b = np.clip(r / dist, 0.0, 1.0)
            cos_b = np.sqrt(1.0 - sin_b * sin_b)
            sin_t = np.sqrt(np.maximum(1.0 - cos_t * cos_t, 0.0))
            bound = np.where(cos_t >= cos_b, 1.0, cos_t * cos_b + sin_t * sin_b)
            imp = imp * np.where(dist > r, np.clip(bound, 0.0, 1.0), 1.0)
        li = self.leaf[k]
        if self.has_planar:
            nl = self.normal[np.maximum(li, 0)]
            behind = (li >= 0) & (np.einsum("ij,ij->i", dv, nl) >= 0) & self.planar[np.maximum(li, 0)]
            imp = np.where(behind, 0.0, imp)
        return imp

    # -- exhaustive tables for few points with many samples each (the probes) -----------------
    def table(self, points: np.ndarray, lightset: LightSet | None = None) -> PickTable:
        """Pick probabilities of every light at each of a few points (V, L), each light by its
        own importance there (the leaf importance and the infinite lights' weights, no tree):
        pbrt-v4's ExhaustiveLightSampler, worth it where thousands of samples share a point.
        With `lightset` (the same lights), a light whose unoccluded contribution is known in
        closed form (LightSet.unoccluded) is weighted by exactly that (summed over rgb) and
        the table carries it (PickTable.known, .value, .axis) for the probe's control variate."""
        v = len(points)
        imp = np.zeros((v, self.n))
        fin = np.nonzero(self.leaf_node >= 0)[0]
        if len(fin):
            k = self.leaf_node[fin]
            pp = np.repeat(points, len(fin), axis=0)
            imp[:, fin] = self._node_importance(np.tile(k, v), pp).reshape(v, len(fin))
        imp[:, self.inf_ids] = self.inf_weight[None, :]
        known = value = axis = None
        if lightset is not None:
            known, value, axis = lightset.unoccluded(points)
            known &= imp > 0  # lights this sampler samples at all
            imp = np.where(known, value.sum(axis=2), imp)
        if self.only >= 0:
            imp[:] = 0.0
            imp[:, self.only] = 1.0
        return PickTable(imp, self.order, known, value, axis)

    # -- interface ----------------------------------------------------------------------------
    def sample(self, p: np.ndarray, u: np.ndarray, nrm: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(light index (N,), its pick probability (N,)) for points p (receiver normals nrm, or
        None for a probe that receives from every direction) and numbers u in [0, 1)."""
        n = len(p)
        idx = np.zeros(n, np.int64)
        pmf = np.zeros(n)
        if self.only >= 0:
            return idx + self.only, pmf + 1.0
        if not self.n:
            return idx, pmf
        if nrm is not None and self.cells is not None:
            inside = self.cells.covers(p)
            if inside.all():
                return self.cells.sample(p, u, nrm)
            if inside.any():
                rest = ~inside
                idx[inside], pmf[inside] = self.cells.sample(p[inside], np.asarray(u)[inside], nrm[inside])
                idx[rest], pmf[rest] = self._tree_sample(p[rest], np.asarray(u)[rest], nrm[rest])
                return idx, pmf
        return self._tree_sample(p, u, nrm)

    def _tree_sample(self, p, u, nrm):
        """sample() by the light BVH."""
        return kernels.bvh_sample(
            np.ascontiguousarray(p, np.float64),
            _NONE if nrm is None else nrm,
            np.asarray(u, np.float64),
            *self._arrays(),
        )

    def pmf(self, p: np.ndarray, idx: np.ndarray, nrm: np.ndarray | None = None) -> np.ndarray:
        """(N,) pick probability of light idx at points p (receiver normals nrm or None)."""
        n = len(p)
        out = np.zeros(n)
        if self.only >= 0:
            return np.where(idx == self.only, 1.0, 0.0)
        if not self.n:
            return out
        if nrm is not None and self.cells is not None:
            inside = self.cells.covers(p)
            if inside.all():
                return self.cells.pmf(p, idx, nrm)
            if inside.any():
                rest = ~inside
                out[inside] = self.cells.pmf(p[inside], np.asarray(idx)[inside], nrm[inside])
                out[rest] = self._tree_pmf(p[rest], np.asarray(idx)[rest], nrm[rest])
                return out
        return self._tree_pmf(p, idx, nrm)

    def _tree_pmf(self, p, idx, nrm):
        """pmf() by the light BVH."""
        return kernels.bvh_pmf(
            np.ascontiguousarray(p, np.float64),
            _NONE if nrm is None else nrm,
            np.asarray(idx, np.int64),
            *self._arrays(),
            self.leaf_node,
            self.infinite,
            self.path_node,
            self.path_side,
        )


class CellTables:
    """Pick tables for surface points by cell: space is cut into cubes of edge `cell` and
    normals into 6 bins (the dominant axis and its sign); a point's row holds every light's
    importance at its cell's centre c for its bin (kernels.cell_importance), normalised.  Each light:
    W / (|l - c|^2 + s^2) (W its tree weight, s^2 = 3/4 cell^2 + its radius^2, a smooth
    stand-in for the distance over the cell) times a bound of the receiver's cosine over the
    bin's cone of normals (half-angle acos(1/sqrt 3)) widened by the angle the light and the
    cell subtend, times for a one-sided planar emitter a bound of its emission cosine widened
    the same way; at least CELL_EPS of the light's weight without those bounds, and 0 only for
    a one-sided planar emitter behind every corner of the cell (it lights nothing there).
    Infinite lights weigh their tree weight.  A cell's row is built the first time a point
    names it and kept (up to CELL_CACHE_BYTES; sample and pmf agree exactly: the same cell
    gives the same row, however the threads met it).  Points beyond CELL_RANGE cells are not
    covered (covers())."""

    def __init__(
        self,
        cell: float,
        centre: np.ndarray,
        radius: np.ndarray,
        weight: np.ndarray,
        normal: np.ndarray,
        planar: np.ndarray,
        inf_ids: np.ndarray,
        inf_weight: np.ndarray,
        order: np.ndarray,
    ):
        self.cell = cell
        self.centre, self.radius, self.weight = centre, radius, weight
        self.normal, self.planar = normal, planar.astype(bool)
        self.inf_ids, self.inf_weight = inf_ids, inf_weight
        self.order = order
        self.fin = np.nonzero(weight > 0)[0]
        self.cache = _RowCache(len(weight))  # the rows built so far

    def covers(self, p: np.ndarray) -> np.ndarray:
        """(N,) the point lies in a cell the tables key (|coordinate| < CELL_RANGE cells)."""
        q = np.floor(np.asarray(p) / self.cell)
        return np.all(np.abs(q) < CELL_RANGE, axis=1)

    def _build(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pmf rows (C, L), cdf rows (C, L + 1) in `order`) of cell keys (C,)."""
        cb = keys % 8
        k = keys // 8
        cq = (
            np.stack(
                [k // (2 * CELL_RANGE) ** 2, (k // (2 * CELL_RANGE)) % (2 * CELL_RANGE), k % (2 * CELL_RANGE)], axis=1
            )
            - CELL_RANGE
        )
        centres = (cq + 0.5) * self.cell
        n = len(self.weight)
        fin = self.fin
        return kernels.cell_tables(
            centres,
            cb.astype(np.int64),
            self.cell,
            self.centre[fin],
            self.radius[fin],
            self.weight[fin],
            self.normal[fin],
            self.planar[fin],
            CELL_EPS,
            CELL_AXIS_SHARE,
            fin,
            n,
            self.inf_ids,
            self.inf_weight,
            self.order,
        )

    def _rows(self, p: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, PickTable]:
        """(row per point, a PickTable holding the rows of the cells and bins the points name).
        Rows are built once per cell and kept (_RowCache), shared by the integrator's threads."""
        q = np.floor(p / self.cell).astype(np.int64) + CELL_RANGE
        a = np.argmax(np.abs(nrm), axis=1)
        b = 2 * a + (nrm[np.arange(len(nrm)), a] < 0)
        key = ((q[:, 0] * (2 * CELL_RANGE) + q[:, 1]) * (2 * CELL_RANGE) + q[:, 2]) * 8 + b
        keys, row = np.unique(key, return_inverse=True)
        slots, table, cdf, guide = self.cache.rows(keys, self._build)
        return slots[row.reshape(-1)], PickTable.from_rows(table, cdf, self.order, guide)

    def sample(self, p: np.ndarray, u: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(light index, pick probability) per point."""
        rows, table = self._rows(p, nrm)
        return table.sample(rows, np.asarray(u, np.float64))

    def pmf(self, p: np.ndarray, idx: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """(N,) pick probability of light idx at each point."""
        rows, table = self._rows(p, nrm)
        return table.pmf(rows, np.asarray(idx, np.int64))


class _RowCache:
    """CellTables' rows by cell key, shared by threads: pmf, cdf and guide rows in arrays that
    grow by doubling under a lock.  A reader keeps the arrays it was handed: rows are only
    ever appended beyond those it uses, and growing copies into new arrays.  Past
    CELL_CACHE_BYTES it starts again empty (the rows it rebuilds are the same)."""

    def __init__(self, n: int):
        self.n = n
        self.lock = threading.Lock()
        self._reset(0)

    def _reset(self, capacity: int) -> None:
        self.slot: dict[int, int] = {}
        self.count = 0
        self.table = np.zeros((capacity, self.n))
        self.cdf = np.zeros((capacity, self.n + 1))
        self.guide = np.zeros((capacity, self.n + 1), np.int64)

    def rows(self, keys: np.ndarray, build) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(slot of each key (C,), pmf, cdf and guide arrays holding them); build(keys) ->
        (pmf rows, cdf rows) for keys not yet held."""
        with self.lock:
            slots = np.array([self.slot.get(k, -1) for k in keys.tolist()], np.int64)
            miss = np.nonzero(slots < 0)[0]
            if len(miss):
                need = self.count + len(miss)
                if need * (3 * self.n + 2) * 8 > CELL_CACHE_BYTES:
                    self._reset(len(keys))
                    slots[:] = -1
                    miss = np.arange(len(keys))
                    need = len(keys)
                if need > len(self.table):
                    cap = max(need, 2 * len(self.table), 64)
                    old = (self.table, self.cdf, self.guide)
                    self.table, self.cdf = np.zeros((cap, self.n)), np.zeros((cap, self.n + 1))
                    self.guide = np.zeros((cap, self.n + 1), np.int64)
                    for new, prev in zip((self.table, self.cdf, self.guide), old):
                        new[: self.count] = prev[: self.count]
                table, cdf = build(keys[miss])
                at = np.arange(self.count, need)
                self.table[at], self.cdf[at] = table, cdf
                self.guide[at] = kernels.table_guide(cdf)
                for k, j in zip(keys[miss].tolist(), at.tolist()):
                    self.slot[k] = j
                slots[miss] = at
                self.count = need
            return slots, self.table, self.cdf, self.guide


class PickTable:
    """Discrete pick distributions, one row per point: sample(rows, u), pmf(rows, idx).  The
    cumulative distribution runs over the lights in `order`.

    Optionally (LightSampler.table with a LightSet) per row and light: `known` (V, L) bool,
    the light's unoccluded `value` (V, L, 3) and mean direction `axis` (V, L, 3)
    (LightSet.unoccluded).  Known lights are light-sampled alone at that point: pmf() reports
    ALONE_PMF for them, so the power heuristic gives radiance a ray finds on them weight 0
    there (and 1 only where their own pdf is 0: a direction their sampling cannot produce)."""

    def __init__(
        self,
        importance: np.ndarray,
        order: np.ndarray | None = None,
        known: np.ndarray | None = None,
        value: np.ndarray | None = None,
        axis: np.ndarray | None = None,
    ):
        imp = np.clip(np.nan_to_num(importance), 0.0, None)
        tot = imp.sum(axis=1, keepdims=True)
        self.table = np.where(tot > 0, imp / np.where(tot > 0, tot, 1.0), 0.0)
        self.n = imp.shape[1]
        self.order = np.arange(self.n) if order is None else np.asarray(order, np.int64)
        cdf = sampling.closed_cdf(self.table[:, self.order])
        cdf[:, -1] = np.where(tot[:, 0] > 0, 1.0, 0.0)
        self._cdf = cdf
        self._guide: np.ndarray | None = None  # kernels.table_guide of the cdf, made on first sample
        self.known = np.zeros(imp.shape, bool) if known is None else (np.asarray(known, bool) & (self.table > 0))
        self.value = value
        self.axis = axis
        self._pmf = np.where(self.known, ALONE_PMF, self.table) if self.known.any() else self.table

    @classmethod
    def from_rows(
        cls, table: np.ndarray, cdf: np.ndarray, order: np.ndarray, guide: np.ndarray | None = None
    ) -> PickTable:
        """A table from rows already normalised (pmfs (V, L)), their cdf (V, L + 1) in `order`
        and optionally its kernels.table_guide."""
        self = cls.__new__(cls)
        self.table, self._cdf, self.order, self._guide = table, cdf, order, guide
        self.n = table.shape[1]
        self.known = np.zeros(table.shape, bool)
        self.value = self.axis = None
        self._pmf = table
        return self

    def sample(self, rows: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(light index, its pick probability) per row for numbers u in [0, 1)."""
        if self._guide is None:
            self._guide = kernels.table_guide(self._cdf)
        return kernels.table_pick(
            self._cdf, self.table, self.order, self._guide, np.asarray(rows, np.int64), np.asarray(u, np.float64)
        )

    def pmf(self, rows: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Pick probability of light idx at rows for MIS: ALONE_PMF for the known
        (light-sampled alone) lights."""
        return self._pmf[rows, idx]

    def control(self, allowed: np.ndarray) -> np.ndarray:
        """(V, 12) unoccluded sum over the known lights that `allowed` (L,) bool lets through:
        L0-like value (rgb) then value x axis ([channel, axis]), in LightSample.value units."""
        v = self.table.shape[0]
        out = np.zeros((v, 12))
        if self.value is None or self.axis is None:
            return out
        w = (self.known & allowed[None, :]).astype(np.float64)
        out[:, :3] = np.einsum("vl,vlc->vc", w, self.value)
        out[:, 3:] = np.einsum("vl,vlc,vlk->vck", w, self.value, self.axis).reshape(v, 9)
        return out


def surface_cell_size(lights: list[Light], tracer) -> float | None:
    """CellTables' cell edge for a scene: CELL_FRACTION of the median distance from the finite
    sampled lights to the surfaces around them (closest hits along 14 directions from each
    light's bounding-sphere centre, less its radius; those that find a surface beyond it), at
    least CELL_MIN_FRACTION of the diagonal of the lights' bounds.
    None (the tree everywhere) with fewer than CELL_TABLE_MIN_LIGHTS sampled lights, more than
    CELL_TABLE_MAX_LIGHTS, fewer than 2 finite ones, or no surface found.  Rays traced: 14 per
    finite light."""
    fin = [light for light in lights if light.light_sampled and not light.infinite]
    n_sampled = sum(1 for light in lights if light.light_sampled)
    if (
        len(fin) < 2
        or not CELL_TABLE_MIN_LIGHTS <= n_sampled <= CELL_TABLE_MAX_LIGHTS
        or tracer is None
        or tracer.empty
    ):
        return None
    cr = [light.bounds() for light in fin]
    c = np.array([b[0] for b in cr], np.float64)
    r = np.array([b[1] for b in cr], np.float64)
    o = np.repeat(c, len(_DIRS), axis=0)
    hits = tracer.closest(o, np.tile(_DIRS, (len(c), 1)))
    gap = hits.t - np.repeat(r, len(_DIRS))
    gap = gap[hits.hit & np.isfinite(gap) & (gap > 0)]
    if not len(gap):
        return None
    extent = float(np.linalg.norm((c + r[:, None]).max(axis=0) - (c - r[:, None]).min(axis=0)))
    return max(CELL_FRACTION * float(np.median(gap)), CELL_MIN_FRACTION * extent)
