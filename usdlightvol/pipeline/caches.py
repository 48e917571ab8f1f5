"""One radiance cache per light volume, so that no volume's values depend on the others.

A cache built from every volume's voxels (the rule until 2026-12-24) took its cell size and its
landing points from all of them: adding a volume 1.5 m away moved the first one's lit side by
+0.22% +- 0.13% at equal seeds (bench/volume_independence.py), and an incremental re-bake of one
volume then disagreed with a full bake.  Here a volume's cache is built from that volume's voxel
centres alone (radiance_cache.RadianceCache.build), with its own random streams, keyed by the
bake's seed and the volume's prim path.  So a volume's numbers depend only on the stage's
geometry and lights, the volume itself, the recipe and the seed: not on which other volumes the
stage has, which are re-baked, their order, or which engine or machine traces them.

A volume smaller than MIN_CACHED_VOXELS traces whole paths (unbiased) and builds no cache: a
build costs about 10^6 rays whatever the volume's size (its landing and gather rays have a floor,
radiance_cache.MIN_LANDING_RAYS), more than such a volume's own paths.  bench/cache_threshold.py,
an n^3 volume in the Cornell sample at the default 1% target, wall seconds with / without a
cache: 1 voxel 0.81 / 0.10, 8 voxels 0.50 / 0.17, 27 voxels 0.47 / 0.31, 64 voxels 0.47 / 0.40
(paths left 19 voxels above the target at the sample cap, the cache 13), 125 voxels 0.56 / 0.81,
512 voxels 0.78 / 2.58.  Below 27 voxels whole paths are 3-8x faster at the same error; from 27
on they are at most 1.5x faster and begin to miss the target at the sample cap (a 27-voxel room
of tests/api/test_defaults.py: 7 voxels over with whole paths, none with a cache).

Caches are built on first use, one at a time (a lock), and the last KEPT of them are kept; a bake
builds those of its volumes before it forks processes (at most PREBUILT of them), so children
share them.  A work unit that finds its volume's cache missing builds it: the same cache, bit for
bit, wherever it is built (the build is deterministic for its seed, whatever the threads).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from usdlightvol.scene.scene import Scene
from usdlightvol.transport import radiance_cache
from usdlightvol.transport.radiance_cache import CacheStats, RadianceCache
from usdlightvol.usd.volumes import LightVolume, voxel_centres

MIN_CACHED_VOXELS = 27  # voxels a volume needs to get a cache of its own (3^3; fewer: whole paths)
KEPT = 4  # caches built on demand kept at once (the rest are built again if asked for)
PREBUILT = 16  # caches a bake builds before it forks, at most (the rest are built on demand)


def cache_seed(seed: int, path: str) -> int:
    """A 63-bit seed of one volume's cache from the bake's seed and the volume's prim path."""
    data = int(seed).to_bytes(8, "little", signed=True) + path.encode()
    return int.from_bytes(hashlib.blake2b(data, digest_size=8, person=b"usdlvcch").digest(), "little") >> 1


def cache_grid(vol: LightVolume) -> LightVolume:
    """The grid a volume's cache is built from: its own, or for a volume laid out by the
    lighting its grid as read (the pilot's), which a farm worker reading the stage also has."""
    return vol if vol.pilot is None else dataclasses.replace(vol, resolution=vol.pilot, pilot=None)


def wants_cache(vol: LightVolume) -> bool:
    """Whether a volume is big enough to pay for its own cache (MIN_CACHED_VOXELS)."""
    return cache_grid(vol).voxel_count >= MIN_CACHED_VOXELS


@dataclass
class Tally:
    """What a process added to its caches since a mark: bake lookups and the builds it made."""

    found: int = 0
    missed: int = 0
    builds: list[CacheStats] = field(default_factory=list)


class VolumeCaches:
    """The caches of a bake's volumes, built on first use (for_receiver), for an integrator's
    `with_cache`.  `stats` sums every build of this process and what children reported (merge)."""

    def __init__(self, integ, scene: Scene, seed: int, threads: int | None = None, target_error: float | None = None):
        self.integ, self.seed, self.threads = integ, int(seed), threads
        self.gathers = radiance_cache.gather_scale(target_error)
        self.h0 = radiance_cache.initial_cell_size(scene)
        self.origin = scene.origin
        self.volumes = {v.path: v for v in scene.volumes}
        self._built: OrderedDict[str, RadianceCache] = OrderedDict()
        self._pinned: set[str] = set()
        self._lock = threading.Lock()
        self.builds: list[CacheStats] = []  # every build's stats (its lookups count on)
        self._extra = [0, 0]  # lookups children counted (merge)

    def for_receiver(self, receiver: str) -> RadianceCache | None:
        """The cache of the volume at prim path `receiver`, built now if need be; None for a
        volume without one (too small, or not a volume of the scene)."""
        with self._lock:
            if receiver in self._built:
                self._built.move_to_end(receiver)
                return self._built[receiver]
            vol = self.volumes.get(receiver)
            if vol is None or not wants_cache(vol):
                return None  # nothing to keep: such a volume never takes a built cache's place
            cache = self._build(vol)
            self._built[receiver] = cache
            unpinned = [p for p in self._built if p not in self._pinned]
            for p in unpinned[: max(0, len(unpinned) - KEPT)]:
                del self._built[p]
            return cache

    def prebuild(self, volumes: Iterable[LightVolume], report: Callable[[str], None] | None = None) -> None:
        """Build (and keep) the caches of up to PREBUILT of `volumes` that want one, before a fork
        (a generated child's is its parent's)."""
        sources = dict.fromkeys(v.source for v in volumes)
        wanted = [v for p in sources if (v := self.volumes.get(p)) is not None and wants_cache(v)][:PREBUILT]
        for vol in wanted:
            with self._lock:
                if vol.path in self._built:
                    self._pinned.add(vol.path)
                    continue
            if report is not None:
                report(f"building the radiance cache of {vol.path}")
            with self._lock:
                self._pinned.add(vol.path)
                self._built[vol.path] = self._build(vol)

    def _build(self, vol: LightVolume) -> RadianceCache:
        vol = cache_grid(vol)
        pts = voxel_centres(vol, 0, vol.voxel_count, self.origin)
        cache = RadianceCache.build(
            self.integ, [pts], self.h0, cache_seed(self.seed, vol.path), self.threads, gathers=self.gathers
        )
        self.builds.append(cache.stats)
        return cache

    # -- counters ----------------------------------------------------------------------------
    def count(self, found: int, missed: int) -> None:
        """Tally bake lookups that no cache of this process counted (a child's)."""
        self._extra[0] += int(found)
        self._extra[1] += int(missed)

    def mark(self) -> tuple[int, int, int]:
        """(found, missed, builds) so far: since() takes the difference."""
        found, missed = self.lookups
        return found, missed, len(self.builds)

    def since(self, mark: tuple[int, int, int]) -> Tally:
        """What this process added since `mark` (a child sends it to its parent: merge)."""
        found, missed = self.lookups
        new = [copy.copy(s) for s in self.builds[mark[2] :]]
        for s in new:
            s.lookups = [0, 0]  # counted in found / missed
        return Tally(found - mark[0], missed - mark[1], new)

    def merge(self, tally: Tally) -> None:
        """Add a child's Tally to this process's counters."""
        self.count(tally.found, tally.missed)
        self.builds.extend(tally.builds)

    @property
    def lookups(self) -> tuple[int, int]:
        """Bake lookups (found, missed) over every cache, children's included."""
        found = self._extra[0] + sum(s.lookups[0] for s in self.builds)
        missed = self._extra[1] + sum(s.lookups[1] for s in self.builds)
        return found, missed

    @property
    def stats(self) -> CacheStats | None:
        """The builds' stats summed (cells, rays, seconds; generations and iterations at most;
        unresolved weighted by gather rays), with `volumes` the number of builds; None if none."""
        if not self.builds:
            return None
        b = self.builds
        gather = sum(s.gather_rays for s in b)
        return CacheStats(
            cells=sum(s.cells for s in b),
            landing_rays=sum(s.landing_rays for s in b),
            gather_rays=gather,
            generations=max(s.generations for s in b),
            iterations=max(s.iterations for s in b),
            unresolved=sum(s.unresolved * s.gather_rays for s in b) / gather if gather else 0.0,
            seconds=sum(s.seconds for s in b),
            cpu_seconds=sum(s.cpu_seconds for s in b),
            rays=sum(s.rays for s in b),
            lookups=list(self.lookups),
            volumes=len(b),
        )
