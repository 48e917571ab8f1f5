"""The one assembly of a bake: scene -> tracer -> integrator -> radiance cache, from one Recipe.

Every engine builds what it traces with through `Assembly`: the bake in this process (its
threads and the processes it forks share the parent's), and each Dask worker from the same
Recipe shipped to it, so a farm bake traces exactly what a local bake traces (the tracer with
the scene's surface data for cut-outs and textures, the same technique switches, the same
cache).  Nothing is built until it is first asked for: an incremental re-bake that keeps every
volume builds no BVH, no integrator and no cache.

    recipe = Recipe.from_options(opts)              # picklable: what decides the numbers
    asm = Assembly(scene, recipe, threads)
    asm.integrator                                  # tracer, integrator and (if used) caches, once
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import usdlightvol.options as table
from usdlightvol.options import DEFAULT_ROUND_SAMPLES, DEFAULT_TARGET_ERROR, BakeOptions
from usdlightvol.pipeline.caches import VolumeCaches
from usdlightvol.scene.scene import Scene
from usdlightvol.transport import radiance_cache
from usdlightvol.transport.integrator import ProbeIntegrator, replicate_split
from usdlightvol.transport.trace import Tracer


@dataclass(frozen=True)
class Recipe:
    """What decides a bake's numbers besides the stage: every engine builds its integrator from
    it (it crosses to Dask workers by pickle), and the inputs hash digests it."""

    samples: int  # direction samples per voxel and round, as asked (rounded: `samples_used`)
    seed: int
    max_depth: int | None  # bounces (None: unbounded, Russian roulette)
    qmc: bool
    time: float | None  # the USD time code read (None: default time)
    strict: bool  # how the scene was read (composition errors, missing textures)
    subdiv_level: int | None
    cache: bool  # build and use the radiance cache (the option, with an unbounded depth)
    cache_target: float | None  # the target error the cache's gathers are made for (None: the default)
    mis: bool
    nee_alone: bool
    spherical_rect_min_solid_angle: float  # sr
    adaptive: bool  # rounds until a target error or a time budget
    target_error: float | None  # the adaptive target (0.0 with a time budget alone; None: fixed count)

    @classmethod
    def from_options(cls, opts: BakeOptions) -> Recipe:
        """The recipe of a bake with these options: without `samples` it is adaptive to
        DEFAULT_TARGET_ERROR in rounds of DEFAULT_ROUND_SAMPLES."""
        auto = opts.samples is None
        target = DEFAULT_TARGET_ERROR if auto and opts.target_error is None else opts.target_error
        adaptive = target is not None or opts.time_budget is not None
        cache = bool(opts.cache) and opts.max_depth is None
        # a time budget bounds the bake: its cache is not made finer for the target (its build is outside the budget)
        cache_target = None if opts.time_budget is not None else (target or None)
        return cls(
            DEFAULT_ROUND_SAMPLES if opts.samples is None else int(opts.samples),
            int(opts.seed),
            opts.max_depth,
            bool(opts.qmc),
            opts.time,
            bool(opts.strict),
            opts.subdiv_level,
            cache,
            cache_target,
            bool(opts.mis),
            bool(opts.nee_alone),
            float(opts.spherical_rect_min_solid_angle),
            adaptive,
            target if target is not None else (0.0 if adaptive else None),
        )

    @property
    def samples_used(self) -> int:
        """Samples per voxel and round after rounding up to the sampler's replicates."""
        return replicate_split(self.samples)[2]

    def numbers(self, opts: BakeOptions) -> dict[str, object]:
        """The options that change the numbers (options.NUMBERS), with the samples as used: the
        inputs hash's settings and what the bake records."""
        record = table.numbers_record(opts)
        record["samples"] = self.samples_used
        record["cache"] = self.cache
        return record


class Assembly:
    """Scene -> tracer -> integrator -> radiance cache for one Recipe, each built on first use."""

    def __init__(self, scene: Scene, recipe: Recipe, threads: int | None = None, tracer: Tracer | None = None):
        self.scene, self.recipe, self.threads = scene, recipe, threads
        if tracer is not None:  # another assembly's (a pilot's): one BVH per bake
            self.__dict__["tracer"] = tracer

    @functools.cached_property
    def tracer(self) -> Tracer:
        """Embree over the scene's triangles, with its surface data (cut-outs, textures)."""
        return Tracer(self.scene.vertices, self.scene.triangles, self.scene.surface)

    @functools.cached_property
    def direct(self) -> ProbeIntegrator:
        """The integrator without the cache (the cache's own gathers trace with it)."""
        r = self.recipe
        return ProbeIntegrator(
            self.scene,
            self.tracer,
            r.samples,
            r.seed,
            self.threads if r.adaptive else 1,
            r.max_depth,
            r.qmc,
            mis=r.mis,
            nee_alone=r.nee_alone,
            spherical_rect_min_solid_angle=r.spherical_rect_min_solid_angle,
        )

    @functools.cached_property
    def cache(self) -> VolumeCaches | None:
        """The radiance caches, one per volume, each built on first use (caches.py); None when
        the recipe uses none."""
        if not self.recipe.cache:
            return None
        return VolumeCaches(self.direct, self.scene, self.recipe.seed, self.threads, self.recipe.cache_target)

    @functools.cached_property
    def integrator(self) -> ProbeIntegrator:
        """The integrator the volumes are traced with (taking the cache's indirect part, if any)."""
        return self.direct.with_cache(self.cache) if self.cache is not None else self.direct

    @property
    def built(self) -> bool:
        """Whether anything (the tracer first) has been built yet."""
        return "tracer" in self.__dict__

    @property
    def cache_stats(self) -> radiance_cache.CacheStats | None:
        """The caches' summed stats, None if none was built (asking builds nothing)."""
        caches = self.__dict__.get("cache")
        return caches.stats if caches is not None else None
