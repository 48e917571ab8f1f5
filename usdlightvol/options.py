"""The one option table of a bake: every option declared once, as a field of BakeOptions.

Each field carries its documentation, bounds, unit and CLI flag in its metadata (`option`); the
CLI's `bake` arguments, `usdlightvol.bake(**keywords)` and the checks all come from this table.
Technique switches (MIS, the radiance cache, light sampling alone after a cache hit, the rect
lights' solid-angle threshold) are fields too: carried to every engine, recorded in the bake's
--json and stats, and part of the inputs hash (pipeline/rebake.py)."""
from __future__ import annotations

from dataclasses import MISSING, dataclass, field, fields

import numpy as np

from usdlightvol.errors import BakeError


DEFAULT_SAMPLES = 2048              # what a voxel is assumed to take when the count is not known (report.py)


# Without --samples a bake is adaptive: rounds of DEFAULT_ROUND_SAMPLES per voxel until its
# estimated error is DEFAULT_TARGET_ERROR of the volume's mean L0, at most DEFAULT_MAX_SAMPLES
DEFAULT_TARGET_ERROR = 0.01


DEFAULT_ROUND_SAMPLES = 256


DEFAULT_MAX_SAMPLES = 16384


MAX_SAMPLES_PER_ROUND = 1 << 20     # the Sobol table of one round is held in memory


MAX_THREADS = 1024
DEFAULT_SHADOW_SAMPLES = 512       # shadow rays per mask voxel and light (pipeline/shadowmask.py)
USD_LAYER_SUFFIXES = (".usda", ".usdc", ".usd")


def doc_field(default=MISSING, doc: str = "", factory=MISSING):
    """A dataclass field whose documentation is kept in its metadata (shown by help())."""
    return field(default=default, default_factory=factory, metadata={"doc": doc})


def documented(cls):
    """Append each field's documentation to the class docstring, so help(cls) shows it."""
    lines = [f"    {f.name}: {f.metadata['doc']}" for f in fields(cls)]
    cls.__doc__ = (cls.__doc__ or "") + "\n\nFields:\n" + "\n".join(lines)
    return cls


@documented
@dataclass
class BakeOptions:
    """What to bake and how well.  Every field has a default; see `bake` for the hooks."""

    samples: int | None = doc_field(None, "Direction samples per voxel and round, 1 to 2^20; without "
                                           "target_error or time_budget a fixed count. None (the default): "
                                           "adaptive to target_error (default 1 %) in rounds of 256, at most "
                                           "max_samples (default 16384). The sampler "
                                           "splits them into 8 independently randomised replicates, so a "
                                           "count that is not a multiple of 8 (above 8) is rounded up; the "
                                           "bake reports it (a warning and BakeResult.samples).")
    seed: int = doc_field(0, "Random seed, 0 to 2^63 - 1; the same seed gives the same result.")
    threads: int | None = doc_field(None, "Workers, 1 to 1024 (None: all cores): on Linux, bakes of at least 2^18 "
                                       "paths run on that many forked processes (bit-identical results), "
                                       "smaller ones on threads.")
    time: float | None = doc_field(None, "USD time code to bake (None: Usd.TimeCode.Default()).")
    max_depth: int | None = doc_field(None, "Maximum path length in bounces, >= 0 (None: unbounded, ended by "
                                         "Russian roulette).")
    target_error: float | None = doc_field(None, "Adaptive: sample each voxel until its estimated error, "
                                              "relative to the volume's mean L0, is below this (> 0; e.g. "
                                              "0.01 = 1 %). Voxels that miss it are reported as a warning.")
    time_budget: float | None = doc_field(None, "Wall seconds for tracing (> 0); the best result so far at the "
                                             "end (the first round of `samples` always completes).")
    max_samples: int | None = doc_field(None, "Adaptive cap of samples per voxel, >= 1 (None: 64 x samples).")
    qmc: bool = doc_field(True, "Scrambled Sobol directions (False: independent random numbers).")
    probes: bool = doc_field(True, "Author the guide Points child that shows the probes in USD viewers.")
    dering: bool = doc_field(False, "Dering L1 in the atlas (L0 + dot(L1, n) >= 0) of volumes whose "
                                 "lightVolume:dering is not authored (an authored token wins); the VDB keeps "
                                 "the raw values.")
    strict: bool = doc_field(False, "Composition errors (unloadable references or payloads, .mtlx documents) "
                                 "and missing textures are errors instead of warnings.")
    subdiv_level: int | None = doc_field(None, "Subdivision surfaces refined this many levels, 0 to 6 (None: "
                                            "automatic from the voxel size).")
    shadow_samples: int = doc_field(DEFAULT_SHADOW_SAMPLES, "Shadow rays per mask voxel and light with "
                                 "pointLightVolume:bakedShadows, 1 to 2^20 (rounded up to a multiple of 8).")
    shadow_blur: bool = doc_field(False, "Blur the shadow masks in the atlas with the 3x3x3 [1, 2, 1] filter "
                                      "(the VDB keeps the raw masks).")
    scheduler: object = doc_field(None, "None: bake in this process. A Dask scheduler address "
                                     "('tcp://host:8786'), 'local:N' (a LocalCluster of N worker processes) "
                                     "or a distributed.Client: the work units run there (pip install "
                                     "usdlightvol[farm]); results are bit-identical to a local bake.")
    force: bool = doc_field(False, "Re-bake every volume, even those whose inputs hash "
                                "(lightVolume:stats:inputsHash) is unchanged since their last bake.")
    cache: bool = doc_field(True, "Radiance cache for the indirect part (cache.py): a voxel ray that hits a "
                               "surface takes direct light there plus cached indirect light instead of a whole "
                               "path (not with max_depth). False: whole paths (unbiased, slower to a given "
                               "error).")


# option name -> (kind, minimum, maximum); kind "int", "float" or "bool"; None bounds are open
_OPTION_RULES = {
    "samples": ("int", 1, MAX_SAMPLES_PER_ROUND), "seed": ("int", 0, 2 ** 63 - 1),
    "threads": ("int", 1, MAX_THREADS), "time": ("float", None, None), "max_depth": ("int", 0, 1 << 16),
    "target_error": ("float", 0.0, None), "time_budget": ("float", 0.0, None),
    "max_samples": ("int", 1, 1 << 31), "qmc": ("bool", None, None), "probes": ("bool", None, None),
    "dering": ("bool", None, None), "strict": ("bool", None, None), "subdiv_level": ("int", 0, 6),
    "shadow_samples": ("int", 1, MAX_SAMPLES_PER_ROUND), "shadow_blur": ("bool", None, None),
    "force": ("bool", None, None), "cache": ("bool", None, None),
}


_OPTIONAL = {"samples", "threads", "time", "max_depth", "target_error", "time_budget", "max_samples", "subdiv_level"}


_EXCLUSIVE_MIN = {"target_error", "time_budget"}


def check_options(opts: BakeOptions) -> None:
    """BakeError naming the option for a wrong type or a value out of range."""
    if not isinstance(opts, BakeOptions):
        raise BakeError(f"options must be a usdlightvol.BakeOptions, got {type(opts).__name__}")
    for name, (kind, lo, hi) in _OPTION_RULES.items():
        value = getattr(opts, name)
        if value is None and name in _OPTIONAL:
            continue
        if kind == "bool":
            if not isinstance(value, (bool, np.bool_)):
                raise BakeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
            continue
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer) if kind == "int"
                                                               else (int, float, np.integer, np.floating)):
            want = "a whole number" if kind == "int" else "a number"
            raise BakeError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
        if kind == "float" and not np.isfinite(value):
            raise BakeError(f"{name} must be finite, got {value!r}")
        if lo is not None and (value <= lo if name in _EXCLUSIVE_MIN else value < lo):
            raise BakeError(f"{name} must be {'>' if name in _EXCLUSIVE_MIN else '>='} {lo}, got {value!r}")
        if hi is not None and value > hi:
            raise BakeError(f"{name} must be <= {hi}, got {value!r}")
    s = opts.scheduler
    if s is not None and not (isinstance(s, str) and s.strip()) and not callable(getattr(s, "submit", None)):
        raise BakeError(f"scheduler must be an address string, 'local:N' or a distributed.Client, got "
                        f"{type(s).__name__} {s!r}")


def merge_options(options: BakeOptions | None, kwargs: dict) -> BakeOptions:
    """options= or keywords, never both; unknown keywords and wrong types are BakeErrors."""
    known = {f.name for f in fields(BakeOptions)}
    unknown = sorted(set(kwargs) - known)
    if unknown:
        raise BakeError(f"unknown bake option {unknown[0]!r}; options are {', '.join(sorted(known))}")
    if options is not None and kwargs:
        raise BakeError(f"options given twice: options= and {', '.join(sorted(kwargs))}=; pass one or the other "
                        "(dataclasses.replace(options, ...) makes a changed copy)")
    opts = BakeOptions(**kwargs) if options is None else options
    check_options(opts)
    return opts
