"""A radiance cache for the indirect part: indirect irradiance on surfaces, in a hash grid.

What it stores.  Per cell, I = E_ind / pi (per RGB channel, radiance units): the irradiance a
diffuse surface point receives from light that other surfaces reflect (every bounce), divided
by pi, so that the indirect radiance the point reflects is albedo(x) * I.  Light straight from
emitters (UsdLux lights, the dome, emissive triangles) is not in it: the integrator samples that
at the hit itself (light sampling, alone or with MIS: the nee_alone option), so sharp shadows
stay sharp and only the smooth indirect part is cached.  D = E_dir / pi per cell is kept too: the next bounce needs it.

Cells.  A cell is keyed by the hit point's quantised position floor(p / h) (bake frame), its
normal's dominant signed axis (6 bins: the floor and the wall of a corner, or the two sides of a
double-sided card, never share a cell) and a part (below); keys are packed into int64 and kept
sorted; a lookup goes through an open-addressing hash table of them (hash_find), -1 for a cell
not in the cache.  The cell edge h
(stage units) is DISTANCE_FRACTION x the median distance from a voxel to where its rays land:
the scale at which the volumes see the surfaces (coarser cells in a small room average the
indirect light over a good part of a wall; measured: +0.3 % mean L0 at 0.47 m cells in a 4 m
room, ~0 at 0.15 m).  It does not shrink with the voxels: finer cells only thin out the gather
rays per cell, and a voxel's share of the cache's noise is about 1 / (its rays x the gather rays
per cell it hits), so at 32^3 on the Cornell sample half-voxel cells (the rule until
2026-12-15) cost 8x the build for no less error (`bench/cache_bias.py --scenes "cornell 32"`
measures the bias of these cells at 32^3 against Mitsuba and against whole paths).

Parts: no light through walls.  A cell's box may hold surface on both sides of an occluder (a
2 cm wall standing on a floor, a door, a partition): one value for both would carry the lit
side's light to the dark side (measured before parts: the dark room beside a lit one at 0.96%
of the lit room's mean, a voxel at 5.7%; bench/cache_leak.py).  So the points of one key are
split by visibility (split): the first landing point anchors part 0 and the points that see it
(both lifted LIFT_FRACTION x h along their normals, a segment that clears the surface they lie
on but not a wall standing on it) join it; the first of the rest anchors part 1, up to PARTS.
Every point that reads a cell, a bake lookup or a gather ray's hit, takes the first part whose
anchor it sees (resolve), or none: a bake lookup then takes the whole path (unbiased), a gather
hit adds nothing (`unresolved`).  A cell's value thus only averages points that see each other.
The test costs one short shadow ray per lookup (31% more rays in the Cornell sample at equal
samples); testing only the cells whose landing points disagreed saved a fifth of that and left
6e-5 of the lit side's mean in the dark room, so every lookup is tested.

How it is built (RadianceCache.build; a bake builds one per volume from that volume's voxels
alone, pipeline/caches.py, so that no volume's values depend on the others):
1. Landing points: LANDING_RAYS uniform directions from every voxel centre given
   (at least MIN_LANDING_RAYS in all: more per voxel in small volumes, since a voxel's share
   of the cache's noise falls with the gather rays it sees; at most MAX_LANDING_RAYS, at least
   MIN_PER_VOXEL per voxel: voxels are then subsampled; the cells, and so the gathers, depend on
   the surfaces the volumes see, not on how finely they are voxelised), first hits on the front of a
   surface (or either side of a double-sided one), offset as the integrator offsets them.
   Cells are made only where these land.
2. Gather: per cell max(MIN_RAYS, GATHER_PER_LANDING x its landing count) cosine rays (capped
   at MAX_GATHER_RAYS in all), each from one of the cell's own landing points picked uniformly
   (so the cell's value averages over the very distribution of points that will look it up;
   the first-order error of a constant per cell cancels).  Each ray's origin takes one light
   sample and the ray's own emitter hits, combined by MIS exactly as the integrator does
   (ProbeIntegrator.gather_segment): D.  The ray's surface hit z gives (cell of z,
   albedo(z)).  Hits in cells not yet in the cache are new landing points: up to GENERATIONS
   rounds of new cells (what voxels see, what that sees, ...).
3. Solve: I_c = mean over c's rays of albedo(z) (D + I)(cell z), a sparse linear system with
   spectral radius <= max albedo < 1, by Jacobi iteration (every bounce, no truncation) until the
   change is below SOLVE_TOLERANCE of the largest value.  Rays whose z has no cell (beyond the
   last generation) add nothing: the `unresolved` fraction reports it.

Bias and noise: the cached value is exact in expectation only where I is constant over a cell.
Its noise would be frozen into the bake, unseen by the replicate-based error estimate, if all
replicates shared one cache: so the gather rays are dealt to K = the integrator's replicates
independent solves, and replicate r looks up solve r (RadianceCache.values); the bake's error
estimate then includes the cache's noise, which more samples per voxel do not shrink (more
GATHER_PER_LANDING does).  bench/cache_bias.py measures the bias against Mitsuba.  Lookups
that miss the cache fall back to the full path (unbiased).  Light linking is applied at the
cache's own points; a cell straddling prims with different links takes their mix.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from usdlightvol.numeric import kernels, sampling
from usdlightvol.numeric.kernels import _njit

DISTANCE_FRACTION = 0.1  # cell edge / median distance from a voxel to where its rays land
LANDING_RAYS = 32  # directions per voxel that find the landing points
MIN_LANDING_RAYS = 1 << 15  # landing rays in all at least (more directions per voxel in small volumes)
MAX_LANDING_RAYS = 1 << 17  # landing rays in all at most (fewer per voxel above it, then voxels subsampled)
MIN_PER_VOXEL = 4  # landing rays per voxel at least (of the voxels that take part)
GATHER_PER_LANDING = 8.0  # gather rays per landing point of a cell (the cache's noise ~ its -1/2 power)
GATHER_TARGET = 0.01  # the target error GATHER_PER_LANDING is for; tighter targets get more (gather_scale)
MAX_GATHER_SCALE = 16.0  # at most this many times the gathers
MIN_RAYS = 16  # gather rays per cell at least
MAX_GATHER_RAYS = 1 << 22  # gather rays per generation at most (rays per cell scaled down above it)
GENERATIONS = 3  # rounds of cells: landing points, then what their rays hit, ...
SOLVE_TOLERANCE = 1e-7  # Jacobi stops when max |change| <= this x max value
CHUNK = 1 << 16  # rays per batch
KEY_BITS = 19  # bits per quantised axis in a key (3 x 19 + 3 normal bits + PART_BITS)
PART_BITS = 2  # bits of a cell's part: the regions of one (position, normal) key that see each other
PARTS = 1 << PART_BITS  # parts per key at most (a point no part's anchor sees is not cached)
LIFT_FRACTION = 0.25  # visibility segments join points lifted this x the cell edge along their normals
_SALT = 0xCAC4E


@_njit
def cell_keys(p, n, inv_h, base):
    """(N,) int64 keys of points p (N, 3) with unit normals n: quantised position
    floor(p / h) - base (KEY_BITS per axis), the normal's dominant signed axis (3 bits) and
    part 0 (PART_BITS); -1 for a point outside the grid's 2^KEY_BITS cells per axis."""
    out = np.empty(p.shape[0], np.int64)
    lim = 1 << KEY_BITS
    for i in range(p.shape[0]):
        q0 = int(np.floor(p[i, 0] * inv_h)) - base[0]
        q1 = int(np.floor(p[i, 1] * inv_h)) - base[1]
        q2 = int(np.floor(p[i, 2] * inv_h)) - base[2]
        if q0 < 0 or q1 < 0 or q2 < 0 or q0 >= lim or q1 >= lim or q2 >= lim:
            out[i] = -1
            continue
        a0, a1, a2 = abs(n[i, 0]), abs(n[i, 1]), abs(n[i, 2])
        if a0 >= a1 and a0 >= a2:
            b = 0 if n[i, 0] >= 0 else 1
        elif a1 >= a2:
            b = 2 if n[i, 1] >= 0 else 3
        else:
            b = 4 if n[i, 2] >= 0 else 5
        out[i] = ((((q0 << KEY_BITS) | q1) << KEY_BITS | q2) << 3 | b) << PART_BITS
    return out


@_njit
def _slot(key, bits):
    """Home slot of a key in a table of 2^bits slots (Fibonacci hashing of its 64 bits)."""
    return np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


@_njit
def hash_slots(keys, bits):
    """(2^bits,) int64 open-addressing table (linear probing) of the index of each of `keys`
    (distinct, >= 0); -1 marks an empty slot."""
    mask = (1 << bits) - 1
    slots = np.full(1 << bits, -1, np.int64)
    for i in range(keys.shape[0]):
        h = _slot(keys[i], bits)
        while slots[h] >= 0:
            h = (h + 1) & mask
        slots[h] = i
    return slots


@_njit
def hash_find(q, keys, slots, bits):
    """(N,) index into `keys` of each key q (N,) (-1 where absent or q < 0), through the
    open-addressing table `slots` (hash_slots): find(keys, q) in O(1) per key."""
    mask = (1 << bits) - 1
    out = np.full(q.shape[0], -1, np.int64)
    for i in range(q.shape[0]):
        k = q[i]
        if k < 0:
            continue
        h = _slot(k, bits)
        while True:
            j = slots[h]
            if j < 0:
                break
            if keys[j] == k:
                out[i] = j
                break
            h = (h + 1) & mask
    return out


@_njit
def take_rows(values, cell, replicate):
    """(N, 3) values[replicate % K, cell] of a (K, C, 3) array (RadianceCache.values)."""
    k = values.shape[0]
    out = np.empty((cell.shape[0], 3))
    for i in range(cell.shape[0]):
        r = replicate[i] % k
        for ch in range(3):
            out[i, ch] = values[r, cell[i], ch]
    return out


@_njit
def add_cached(c0, pid, beta, albedo, cell, indirect, per_replicate, replicates):
    """c0[pid[i]] += beta[i] albedo[i] indirect[r % K, cell[i]] for every i with cell[i] >= 0,
    r = (pid[i] // per_replicate) % replicates the path's replicate (RadianceCache.add_to)."""
    k = indirect.shape[0]
    for i in range(cell.shape[0]):
        c = cell[i]
        if c < 0:
            continue
        p = pid[i]
        r = ((p // per_replicate) % replicates) % k
        for ch in range(3):
            c0[p, ch] += beta[i, ch] * albedo[i, ch] * indirect[r, c, ch]


@_njit
def jacobi_step(src, dst, albedo, inv_count, direct, value, out):
    """out[c] = sum over rays r from cell src[r] of albedo[r] (direct + value)[dst[r]] * inv_count[c]
    (dst -1: nothing)."""
    out[:] = 0.0
    for r in range(src.shape[0]):
        z = dst[r]
        if z < 0:
            continue
        c = src[r]
        s = inv_count[c]
        for ch in range(3):
            out[c, ch] += albedo[r, ch] * (direct[z, ch] + value[z, ch]) * s


@dataclass
class CacheStats:
    """What building the cache cost and covered."""

    cells: int = 0
    landing_rays: int = 0
    gather_rays: int = 0
    generations: int = 0
    iterations: int = 0
    unresolved: float = 0.0  # fraction of gather rays whose hit had no cell
    seconds: float = 0.0  # wall seconds of the build
    cpu_seconds: float = 0.0  # process CPU seconds of the build
    rays: int = 0  # rays traced for it (closest and shadow)
    lookups: list[int] = field(default_factory=lambda: [0, 0])  # bake lookups (found, missed)
    volumes: int = 1  # caches these stats are of (pipeline/caches.py sums one per volume)


@dataclass
class RadianceCache:
    """Cells (sorted int64 keys) with I = E_ind / pi and D = E_dir / pi, (K, C, 3) each: K
    independent solves (one per replicate of the integrator, see build)."""

    cell_size: float
    base: np.ndarray  # (3,) int64 quantised origin of the key grid
    keys: np.ndarray  # (C,) int64, sorted
    indirect: np.ndarray  # (K, C, 3) E_ind / pi
    direct: np.ndarray  # (K, C, 3) E_dir / pi
    stats: CacheStats
    slots: np.ndarray | None = field(default=None, repr=False)  # hash table of keys (hash_slots)
    anchors: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)  # (C, 3) lifted

    @property
    def lift(self) -> float:
        """How far points are lifted along their normals for the visibility tests (stage units)."""
        return LIFT_FRACTION * self.cell_size

    @classmethod
    def empty(
        cls, cell_size: float, lo: np.ndarray, hi: np.ndarray, replicates: int, stats: CacheStats | None = None
    ) -> RadianceCache:
        """A cache without cells whose key grid covers the box [lo, hi] (the cell edge doubled
        until it fits in 2^20 cells per axis)."""
        h = float(cell_size)
        while np.max((hi - lo) / h) >= (1 << KEY_BITS) - 4:
            h *= 2.0
        base = np.floor(lo / h).astype(np.int64) - 1
        z = np.zeros((replicates, 0, 3))
        return cls(h, base, np.zeros(0, np.int64), z, z.copy(), stats or CacheStats())

    def values(self, cell: np.ndarray, replicate: np.ndarray) -> np.ndarray:
        """(N, 3) I of cells (>= 0) for the integrator's replicates (taken modulo K)."""
        return take_rows(self.indirect, np.asarray(cell, np.int64), np.asarray(replicate, np.int64))

    def add_to(
        self,
        c0: np.ndarray,
        pid: np.ndarray,
        beta: np.ndarray,
        albedo: np.ndarray,
        cell: np.ndarray,
        per_replicate: int,
        replicates: int,
    ) -> None:
        """c0[pid] += beta albedo I(cell) for the paths whose cell >= 0, path p of the
        integrator's replicate (p // per_replicate) % replicates looking up that solve."""
        add_cached(c0, pid, beta, albedo, cell, self.indirect, int(per_replicate), int(replicates))

    def index(self) -> np.ndarray:
        """The hash table of the keys (made once: before worker processes fork, see build)."""
        if self.slots is None:
            bits = max(4, int(np.ceil(np.log2(2 * len(self.keys) + 1))))
            self.slots = hash_slots(self.keys, bits)
        return self.slots

    def keys_of(self, p: np.ndarray, n: np.ndarray) -> np.ndarray:
        """(N,) keys of points (bake frame) with unit normals (-1 outside the grid)."""
        return cell_keys(
            np.ascontiguousarray(p, np.float64), np.ascontiguousarray(n, np.float64), 1.0 / self.cell_size, self.base
        )

    def index_of(self, q: np.ndarray) -> np.ndarray:
        """(N,) index of each key q in self.keys, -1 where absent (the hash table)."""
        if not len(self.keys):
            return np.full(len(q), -1, np.int64)
        slots = self.index()
        return hash_find(np.asarray(q, np.int64), self.keys, slots, int(len(slots)).bit_length() - 1)

    def lookup(self, p: np.ndarray, n: np.ndarray, tracer) -> np.ndarray:
        """(N,) cell index of points p (N, 3, bake frame) with unit normals n, -1 if not cached:
        the first part of the point's key whose anchor the point sees (visible, a Tracer)."""
        return resolve(self.index_of, self.anchors, self.keys_of(p, n), p, n, self.lift, tracer)

    def for_receiver(self, receiver: str) -> RadianceCache:
        """This cache, for every receiver (the integrator asks its cache source per volume;
        pipeline/caches.py gives each volume its own)."""
        return self

    def count(self, found: int, missed: int) -> None:
        """Tally bake lookups (the integrator calls it; thread-safe enough for counters)."""
        self.stats.lookups[0] += int(found)
        self.stats.lookups[1] += int(missed)

    @classmethod
    def build(
        cls,
        integ,
        points: list[np.ndarray],
        cell_size: float,
        seed: int = 0,
        threads: int | None = None,
        replicates: int | None = None,
        gathers: float = 1.0,
    ) -> RadianceCache:
        """The cache for probes at `points` (a list of (N_i, 3) arrays, bake frame, one per
        volume) with cell edge at most `cell_size` (stage units; DISTANCE_FRACTION x the median
        distance from the points to their landing points where that is smaller), using integ's tracer, lights and
        light sampling (an integrate.ProbeIntegrator).  Each cell's gather rays are dealt
        round-robin to `replicates` (default integ.replicates) independent solves, replicate r
        of the bake looking up solve r: the bake's replicate spread then includes the cache's
        own noise, so its error estimate stays honest.  `gathers` scales the gather rays (and
        their cap; gather_scale).  Deterministic for a seed."""
        t0, c0 = time.perf_counter(), time.process_time()
        rays0 = integ.tracer.rays
        if not cell_size > 0 or not np.isfinite(cell_size):
            raise ValueError(f"cache cell size must be positive and finite, got {cell_size!r}")
        verts = integ.scene.vertices
        lo = verts.min(axis=0) if len(verts) else np.zeros(3)
        hi = verts.max(axis=0) if len(verts) else np.ones(3)
        stats = CacheStats()
        nrep = max(1, int(replicates if replicates is not None else integ.replicates))
        cache = cls.empty(float(cell_size), lo, hi, nrep, stats)
        rng = np.random.default_rng([int(seed), _SALT])
        pts = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in points]) if points else np.zeros((0, 3))
        if integ.tracer.empty or not len(pts):
            return cache._done(t0, c0, rays0, integ)
        per = max(LANDING_RAYS, -(-MIN_LANDING_RAYS // len(pts)))
        per = max(MIN_PER_VOXEL, min(per, MAX_LANDING_RAYS // len(pts)))
        if len(pts) * per > MAX_LANDING_RAYS:
            pts = pts[np.sort(rng.choice(len(pts), MAX_LANDING_RAYS // per, replace=False))]
        o = np.repeat(pts, per, axis=0)
        d = sampling.uniform_sphere(rng.random((len(o), 2)))
        stats.landing_rays = len(o)
        lp, ln, lprim, lray = _landings(integ, o, d, threads, seed)  # first hits
        if len(lp):  # the distance-adaptive bound
            t_med = float(np.median(np.linalg.norm(lp - o[lray], axis=1)))
            if 0 < DISTANCE_FRACTION * t_med < cache.cell_size:
                cache = cls.empty(DISTANCE_FRACTION * t_med, lo, hi, nrep, stats)
        # each voxel's directions dealt to the solves; no earlier generation's hits behind them
        land: tuple = (lp, ln, lprim, (lray % per) % nrep, None)
        keys_all: list[np.ndarray] = []  # per generation: its new cells' keys
        known, known_anchors = np.zeros(0, np.int64), np.zeros((0, 3))  # every cell so far, sorted, and its anchor
        ray_cell, ray_rep, ray_direct = [], [], []  # per gather ray: its cell (over all generations), solve, D
        hit_cell, hit_rep, hit_albedo = [], [], []  # per gather ray that hit a surface
        hit_key: list[np.ndarray] = []  # its cell's key (-1: none; a new cell's, set by the next split)
        ncell = 0
        for gen in range(GENERATIONS):
            lp, ln, lprim, lrep, lhit = land
            q = cache.keys_of(lp, ln)
            ok = q >= 0  # (hits in known cells were left out by _gather)
            lp, ln, lprim, lrep, q = lp[ok], ln[ok], lprim[ok], lrep[ok], q[ok]
            if not len(q):
                break
            k, ukeys, uanchors = split(integ.tracer, q, lp, ln, cache.lift)
            if lhit is not None:  # the hits that brought these points in find their cells now
                hit_key[-1][lhit[ok]] = k
            ok = k >= 0  # a point no anchor sees makes no cell
            lp, ln, lprim, lrep, k = lp[ok], ln[ok], lprim[ok], lrep[ok], k[ok]
            stats.generations = gen + 1
            _, inv = np.unique(k, return_inverse=True)  # the cells of ukeys, in their order
            inv = inv.reshape(-1)
            order = np.lexsort((lrep, inv))  # by cell, then solve
            lp, ln, lprim, k, inv, lrep = lp[order], ln[order], lprim[order], k[order], inv[order], lrep[order]
            count = np.bincount(inv, minlength=len(ukeys))
            start = np.cumsum(count) - count
            count_r = np.bincount(inv * nrep + lrep, minlength=len(ukeys) * nrep)
            start_r = np.cumsum(count_r) - count_r
            nray = np.maximum(max(MIN_RAYS, nrep), np.round(gathers * GATHER_PER_LANDING * count)).astype(np.int64)
            cap = gathers * MAX_GATHER_RAYS
            if nray.sum() > cap:
                nray = np.maximum(nrep, np.floor(nray * (cap / nray.sum()))).astype(np.int64)
            cell = np.repeat(np.arange(len(ukeys)), nray)
            within = np.arange(len(cell)) - np.repeat(np.cumsum(nray) - nray, nray)
            # solve r's rays start from the cell's landing points of solve r (all of them if it has none)
            cr = cell * nrep + within % nrep
            own = count_r[cr] > 0
            s0, n0 = np.where(own, start_r[cr], start[cell]), np.where(own, count_r[cr], count[cell])
            pick = s0 + np.minimum((rng.random(len(cell)) * n0).astype(np.int64), n0 - 1)
            keys_all.append(ukeys)
            merged = np.argsort(np.concatenate([known, ukeys]), kind="stable")
            known = np.concatenate([known, ukeys])[merged]
            known_anchors = np.concatenate([known_anchors, uanchors])[merged]
            g = _gather(
                integ,
                cache,
                lp[pick],
                ln[pick],
                lprim[pick],
                (known, known_anchors),
                threads,
                seed,
                gen,
            )
            ray_cell.append(cell + ncell)
            ray_rep.append(within % nrep)
            ray_direct.append(g.direct)
            hit_cell.append(cell[g.ray] + ncell)
            hit_rep.append(within[g.ray] % nrep)
            hit_key.append(g.key)
            hit_albedo.append(g.albedo)
            ncell += len(ukeys)
            land = (g.z, g.nz, g.zprim, within[g.zray] % nrep, g.znew)
            stats.gather_rays += len(cell)
        if not keys_all:
            return cache._done(t0, c0, rays0, integ)
        # cells in key order; D per cell; every hit's (source cell, destination cell or -1, albedo)
        keys = np.concatenate(keys_all)
        order = np.argsort(keys, kind="stable")
        rank = np.empty(ncell, np.int64)
        rank[order] = np.arange(ncell)
        keys = keys[order]
        # the K solves as one system over flat indices r C + c
        src = np.concatenate(ray_rep) * ncell + rank[np.concatenate(ray_cell)]
        dval = np.concatenate(ray_direct)
        size = nrep * ncell
        counts = np.bincount(src, minlength=size).astype(np.float64)
        inv_count = 1.0 / np.maximum(counts, 1.0)
        direct = np.stack([np.bincount(src, dval[:, ch], minlength=size) for ch in range(3)], axis=1)
        direct *= inv_count[:, None]
        rep_hit = np.concatenate(hit_rep)
        hit_src = rep_hit * ncell + rank[np.concatenate(hit_cell)]
        dst = find(keys, np.concatenate(hit_key))
        stats.unresolved = float(np.sum(dst < 0) / max(1, len(src)))
        dst = np.where(dst >= 0, rep_hit * ncell + dst, -1)
        alb = np.ascontiguousarray(np.concatenate(hit_albedo), np.float64)
        value = np.zeros((size, 3))
        nxt = np.zeros((size, 3))
        top = max(float(direct.max()), 1e-300)
        it = 0
        for it in range(1, 10000):  # noqa: B007  (the count is kept after the loop)
            jacobi_step(hit_src, dst, alb, inv_count, direct, value, nxt)
            change = float(np.max(np.abs(nxt - value)))
            value, nxt = nxt, value
            top = max(top, float(value.max()))
            if change <= SOLVE_TOLERANCE * top:
                break
        stats.iterations = it
        cache.keys = keys
        cache.anchors = known_anchors  # the keys' sorted order: known is `keys` (each key new once)
        cache.index()
        cache.indirect, cache.direct = value.reshape(nrep, ncell, 3), direct.reshape(nrep, ncell, 3)
        stats.cells = ncell
        return cache._done(t0, c0, rays0, integ)

    def _done(self, t0: float, c0: float, rays0: int, integ) -> RadianceCache:
        self.stats.seconds = time.perf_counter() - t0
        self.stats.cpu_seconds = time.process_time() - c0
        self.stats.rays = integ.tracer.rays - rays0
        return self


def find(keys: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(N,) index of each query key in the sorted keys, -1 where absent (or the query is -1)."""
    if not len(keys):
        return np.full(len(query), -1, np.int64)
    i = np.minimum(np.searchsorted(keys, query), len(keys) - 1)
    return np.where((keys[i] == query) & (query >= 0), i, -1).astype(np.int64)


def visible(tracer, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) bool: nothing lies between points a and b (N, 3 each; a point sees itself)."""
    d = b - a
    dist = np.linalg.norm(d, axis=1)
    out = np.ones(len(a), bool)
    far = np.nonzero(dist > 0)[0]
    if len(far):
        out[far] = ~tracer.occluded(a[far], d[far] / dist[far, None], dist[far])
    return out


def resolve(index_of, anchors: np.ndarray, q: np.ndarray, p: np.ndarray, n: np.ndarray, lift: float, tracer):
    """(N,) cell of each point p (normal n, part-0 key q): the first part of its key whose
    anchor (lifted, `anchors`) it sees from p lifted by `lift` along n; -1 if none is seen or
    the key has no cell.  index_of maps keys to cell indices (-1: absent).  Every point is
    tested, in every cell: a cell whose landing points all saw its anchor may still hold a
    point that does not (skipping those tests left 6e-5 of the lit side's light behind a wall,
    bench/cache_leak.py, for 20% fewer rays)."""
    out = np.full(len(q), -1, np.int64)
    rows = np.nonzero(q >= 0)[0]
    lifted = p + lift * n
    for part in range(PARTS):
        if not len(rows):
            break
        cell = index_of(q[rows] + part)
        has = cell >= 0
        rows, cell = rows[has], cell[has]
        vis = visible(tracer, lifted[rows], anchors[cell])
        out[rows[vis]] = cell[vis]
        rows = rows[~vis]
    return out


def split(tracer, q: np.ndarray, p: np.ndarray, n: np.ndarray, lift: float):
    """Cells of new landing points p (normals n, part-0 keys q >= 0): the first point of a key
    (in array order) anchors its part 0, the points that see it join it; the first of the rest
    anchors part 1, and so on up to PARTS.  Returns (keys with part (N,), -1 for a point no
    anchor sees; the cells' keys (M,) sorted; their lifted anchors (M, 3))."""
    key = np.full(len(q), -1, np.int64)
    rows = np.arange(len(q))
    lifted = p + lift * n
    cells, anchors = [], []
    for part in range(PARTS):
        if not len(rows):
            break
        uq, first, inv = np.unique(q[rows], return_index=True, return_inverse=True)
        a = rows[first]
        vis = visible(tracer, lifted[rows], lifted[a[inv.reshape(-1)]])
        key[rows[vis]] = q[rows[vis]] + part
        cells.append(uq + part)
        anchors.append(lifted[a])
        rows = rows[~vis]
    if not cells:
        return key, np.zeros(0, np.int64), np.zeros((0, 3))
    keys, anchor = np.concatenate(cells), np.concatenate(anchors)
    order = np.argsort(keys)
    return key, keys[order], anchor[order]


def _chunks(n: int, threads: int | None, work) -> list:
    """work(index, slice) over CHUNK-sized slices of range(n), on threads; results in order."""
    items = [(i, slice(s, min(s + CHUNK, n))) for i, s in enumerate(range(0, n, CHUNK))]
    if threads and threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(threads) as pool:
            return list(pool.map(lambda it: work(*it), items))
    return [work(*it) for it in items]


def _landings(integ, o: np.ndarray, d: np.ndarray, threads, seed: int):
    """First front-face hits of rays (o, d): (offset points, normals toward the ray, prims, ray indices)."""
    sc = integ.scene

    def work(i, s):
        integ.tracer.salt(seed, _SALT, 0xF, i)
        h = integ.tracer.closest(o[s], d[s])
        keep, org, ns, _ = kernels.surface_hits(o[s], d[s], h.prim, h.t, h.error, integ.normals, sc.double_sided)
        return org, ns, sc.prim_of[h.prim[keep]], keep + s.start

    parts = _chunks(len(o), threads, work)
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return tuple(np.concatenate(x) for x in zip(*parts))


@dataclass
class _Gathered:
    direct: np.ndarray  # (R, 3) E_dir / pi estimate per ray (its origin's NEE + its own emitter hits, MIS)
    ray: np.ndarray  # (H,) rays that hit a surface
    key: np.ndarray  # (H,) the hits' cell keys
    albedo: np.ndarray  # (H, 3) float32 albedo at the hits
    z: np.ndarray  # (M, 3) offset hit points in cells not yet known (the next landing points)
    zray: np.ndarray  # (M,) their rays
    nz: np.ndarray  # (M, 3) their normals toward the ray
    zprim: np.ndarray  # (M,) their prims
    znew: np.ndarray  # (M,) their places among the hits (ray, key, albedo)


def _gather(
    integ,
    cache: RadianceCache,
    p: np.ndarray,
    n: np.ndarray,
    prims: np.ndarray,
    cells: tuple[np.ndarray, np.ndarray],
    threads,
    seed: int,
    gen: int,
) -> _Gathered:
    """One cosine ray per point p (offset, normal n): direct light at p (light sample + the
    ray's emitter hits, MIS) and the ray's surface hit: its albedo and its cell among the cells
    so far (sorted keys and lifted anchors: resolve; -1 when the hit sees no part), or,
    where no cell has its position and normal yet, -1 and the point itself (a landing point of
    the next generation)."""

    known, anchors = cells

    def find_known(q):
        return find(known, q)

    def work(i, s):
        rng = np.random.default_rng([int(seed), _SALT, gen, i])
        integ.tracer.salt(seed, _SALT, gen, i)
        po, no, pr = p[s], n[s], prims[s]
        c, out = integ.gather_segment(po, no, pr, rng)
        if not out:
            e = np.zeros((0, 3))
            z0 = np.zeros(0, np.int64)
            return c, z0, z0, e.astype(np.float32), e, z0, e, z0, np.zeros(0, bool)
        pid, z, nz, tri, alb = (np.concatenate(x) for x in zip(*out))
        q = cache.keys_of(z, nz)
        new = (find(known, q) < 0) & (q >= 0)
        cell = resolve(find_known, anchors, np.where(new, -1, q), z, nz, cache.lift, integ.tracer)
        key = np.where(cell >= 0, known[np.maximum(cell, 0)] if len(known) else -1, -1)
        return (
            c,
            pid + s.start,
            key,
            alb.astype(np.float32),
            z[new],
            pid[new] + s.start,
            nz[new],
            integ.scene.prim_of[tri[new]],
            new,
        )

    parts = _chunks(len(p), threads, work)
    if not parts:
        e = np.zeros((0, 3))
        z0 = np.zeros(0, np.int64)
        return _Gathered(e, z0, z0, e.astype(np.float32), e, z0, e, z0, z0)
    g = [np.concatenate(x) for x in zip(*parts)]
    g[-1] = np.nonzero(g[-1])[0]
    return _Gathered(*g)


def gather_scale(target_error: float | None) -> float:
    """How many times GATHER_PER_LANDING a bake to `target_error` (relative, None: a fixed
    sample count) takes: (GATHER_TARGET / target)^2, from 1 up to MAX_GATHER_SCALE.  The cache's
    noise does not fall with samples per voxel, only as gathers^-1/2: a floor under the error
    (window room, 16384 samples: estimated 0.70% with 8 gathers per landing, 0.47% with 32), so
    a tighter target needs a finer cache to be reachable."""
    if target_error is None or not target_error > 0 or target_error >= GATHER_TARGET:
        return 1.0
    return float(min(MAX_GATHER_SCALE, (GATHER_TARGET / target_error) ** 2))


def initial_cell_size(scene) -> float:
    """The cell edge the cache starts from (stage units): a sixteenth of the scene's extent,
    refined to DISTANCE_FRACTION x the median landing distance once the landing rays are in."""
    return scene.extent() / 16.0
