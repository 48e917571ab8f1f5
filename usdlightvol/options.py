"""The one option table of a bake: every option declared once, as a field of BakeOptions.

Each field's metadata holds its `Spec`: help text, unit, bounds, CLI flag and whether it changes
the numbers.  The CLI's `bake` arguments (cli.py), `usdlightvol.bake(**keywords)`, the checks,
the inputs hash (pipeline/rebake.py) and what a bake records of its options all come from here.
Technique switches (MIS, the radiance cache, light sampling alone after a cache hit, the rect
lights' solid-angle threshold) are fields like any other: carried to every engine (threads,
processes, Dask workers) inside the bake's Recipe (pipeline/assembly.py), never module globals.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from usdlightvol.errors import BakeError

if TYPE_CHECKING:
    from distributed import Client

DEFAULT_SAMPLES = 2048  # what a voxel is assumed to take when the count is not known (views/report.py)
# Without `samples` a bake is adaptive: rounds of DEFAULT_ROUND_SAMPLES per voxel until its
# estimated error is DEFAULT_TARGET_ERROR of the volume's mean L0, at most DEFAULT_MAX_SAMPLES
DEFAULT_TARGET_ERROR = 0.01
DEFAULT_ROUND_SAMPLES = 256
DEFAULT_MAX_SAMPLES = 16384
MAX_SAMPLES_PER_ROUND = 1 << 20  # the Sobol table of one round is held in memory
MAX_THREADS = 1024
DEFAULT_SHADOW_SAMPLES = 512  # shadow rays per mask voxel and light (pipeline/shadowmask.py)
SPHERICAL_RECT_MIN_SOLID_ANGLE = 0.02  # sr; below this, area sampling of a rect light is as good and cheaper
USD_LAYER_SUFFIXES = (".usda", ".usdc", ".usd")


@dataclass(frozen=True)
class Spec:
    """What the table says of one option besides its name, type and default."""

    help: str  # one text: the CLI's --help and the API's documentation
    kind: str  # "int", "float", "bool", "str", "choice" or "scheduler"
    unit: str = ""  # e.g. "samples per voxel", "s", "sr"
    minimum: float | None = None
    maximum: float | None = None
    exclusive: bool = False  # the minimum itself is not allowed
    optional: bool = False  # None is allowed (and means what the help says)
    flag: str | None = None  # the CLI flag; for a bool that defaults to True, the flag turns it off
    metavar: str | None = None
    numbers: bool = False  # changes the baked numbers: in the inputs hash and the bake's record
    technique: bool = False  # a technique switch (for measurement; the defaults are the best known)
    schema: str | None = None  # the USD attribute that overrides it per volume, where there is one
    choices: tuple[str, ...] = ()  # kind "choice": the allowed words


def option(default: Any, help: str, kind: str, **spec: Any) -> Any:
    """A BakeOptions field with its Spec in the metadata."""
    return field(default=default, metadata={"spec": Spec(help, kind, **spec), "doc": help})


T = TypeVar("T")


def doc_field(default: Any = dataclasses.MISSING, doc: str = "", factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field of a result class whose documentation is kept in its metadata."""
    return field(default=default, default_factory=factory, metadata={"doc": doc})


def documented(cls: type[T]) -> type[T]:
    """Append each field's documentation (a Spec's help, or doc_field's doc) to the class
    docstring, so help(cls) shows it."""

    def doc(f: dataclasses.Field[Any]) -> str:
        spec = f.metadata.get("spec")
        return spec.help if spec is not None else str(f.metadata.get("doc", ""))

    lines = [f"    {f.name}: {doc(f)}" for f in fields(cls)]  # type: ignore[arg-type]
    cls.__doc__ = (cls.__doc__ or "") + "\n\nFields:\n" + "\n".join(lines)
    return cls


@documented
@dataclass
class BakeOptions:
    """What to bake and how well.  Every field has a default; see `usdlightvol.bake` for the hooks."""

    samples: int | None = option(
        None,
        "a fixed count of direction samples per voxel, 1 to 1048576 (rounded up to a multiple of the "
        "sampler's 8 independent replicates, reported); with target_error or time_budget the samples per "
        "round (default: adaptive to a 1% error in rounds of 256, at most 16384)",
        "int",
        unit="samples per voxel",
        minimum=1,
        maximum=MAX_SAMPLES_PER_ROUND,
        optional=True,
        flag="--samples",
        metavar="N",
        numbers=True,
    )
    seed: int = option(
        0,
        "random seed >= 0; same seed, same result (default 0)",
        "int",
        minimum=0,
        maximum=2**63 - 1,
        flag="--seed",
        numbers=True,
    )
    threads: int | None = option(
        None,
        "workers, 1 to 1024 (default: all cores; forked processes on Linux for bakes of 2^18 paths or more, "
        "else threads; results are bit-identical either way)",
        "int",
        minimum=1,
        maximum=MAX_THREADS,
        optional=True,
        flag="--threads",
    )
    time: float | None = option(
        None, "USD time code to bake (default: the default time)", "float", optional=True, flag="--time", metavar="T"
    )
    max_depth: int | None = option(
        None,
        "maximum path length in bounces, >= 0 (default: unbounded, ended by Russian roulette; a bounded "
        "depth bakes without the radiance cache)",
        "int",
        unit="bounces",
        minimum=0,
        maximum=1 << 16,
        optional=True,
        flag="--max-depth",
        metavar="N",
        numbers=True,
    )
    target_error: float | None = option(
        None,
        "adaptive: keep sampling each voxel (in rounds of samples) until its error, judged from its "
        "neighbours' variance so that the stop is independent of its own estimate, is below E, relative to "
        "the volume's mean L0 (default 0.01 = 1% unless samples is given); voxels that miss it are reported "
        "in a warning",
        "float",
        unit="relative",
        minimum=0.0,
        exclusive=True,
        optional=True,
        flag="--target-error",
        metavar="E",
        numbers=True,
    )
    time_budget: float | None = option(
        None,
        "stop tracing after S wall seconds with the best result so far (the first round of samples always completes)",
        "float",
        unit="s",
        minimum=0.0,
        exclusive=True,
        optional=True,
        flag="--time-budget",
        metavar="S",
        numbers=True,
    )
    max_samples: int | None = option(
        None,
        "adaptive cap of samples per voxel (default 64 x samples, or 16384)",
        "int",
        unit="samples per voxel",
        minimum=1,
        maximum=1 << 31,
        optional=True,
        flag="--max-samples",
        metavar="N",
        numbers=True,
    )
    qmc: bool = option(
        True,
        "scrambled Sobol directions (off: independent random numbers)",
        "bool",
        flag="--no-qmc",
        numbers=True,
        technique=True,
    )
    probes: bool = option(
        True, "author the guide Points child that shows the probes in USD viewers", "bool", flag="--no-probes"
    )
    dering: bool = option(
        False,
        "dering L1 in the atlas as the reference system does at pack time (L1 <- normalize(L1) min(L0, "
        "0.565 |L1|), so L0 + dot(L1, n) >= 0) for volumes whose lightVolume:dering is not authored (an "
        "authored token wins); the .vdb stays raw",
        "bool",
        flag="--dering",
        schema="lightVolume:dering",
    )
    strict: bool = option(
        False,
        "composition errors (unloadable references, .mtlx documents) and missing textures are errors "
        "(default: one warning each, the rest of the stage bakes)",
        "bool",
        flag="--strict",
    )
    subdiv_level: int | None = option(
        None,
        "refine subdivision surfaces N levels, 0 to 6 (default: automatic from the voxel size)",
        "int",
        unit="levels",
        minimum=0,
        maximum=6,
        optional=True,
        flag="--subdiv-level",
        metavar="N",
    )
    shadow_samples: int = option(
        DEFAULT_SHADOW_SAMPLES,
        "shadow rays per mask voxel and light with pointLightVolume:bakedShadows, 1 to "
        "1048576 (default 512; rounded up to a multiple of 8)",
        "int",
        unit="rays per voxel and light",
        minimum=1,
        maximum=MAX_SAMPLES_PER_ROUND,
        flag="--shadow-samples",
        metavar="N",
    )
    shadow_blur: bool = option(
        False,
        "blur the baked shadow masks in the atlas with the 3x3x3 [1, 2, 1] filter (the .vdb keeps the raw "
        "masks; `usdlightvol pack` re-applies it)",
        "bool",
        flag="--shadow-blur",
    )
    scheduler: str | Client | None = option(
        None,
        "run the work units on a Dask distributed cluster: a scheduler address (tcp://host:8786), local:N "
        "for a LocalCluster of N worker processes, or (from Python) a distributed.Client (pip install "
        "usdlightvol[farm]); results are bit-identical to a local bake",
        "scheduler",
        optional=True,
        flag="--scheduler",
        metavar="ADDRESS",
    )
    resolution_mode: str | None = option(
        None,
        "for this bake, every volume's lightVolume:resolutionMode: uniform (one grid) or lighting (a pilot "
        "finds where the light varies and the voxel budget goes there, as generated child volumes; "
        "additive volumes stay uniform); default: each volume's own",
        "choice",
        optional=True,
        flag="--resolution-mode",
        metavar="MODE",
        choices=("uniform", "lighting"),
        schema="lightVolume:resolutionMode",
    )
    voxel_budget: int | None = option(
        None,
        "for this bake, every lighting volume's lightVolume:voxelBudget: the most voxels it and its "
        "children may have (0: a quarter of its grid); default: each volume's own",
        "int",
        unit="voxels",
        minimum=0,
        maximum=1 << 40,
        optional=True,
        flag="--voxel-budget",
        metavar="N",
        schema="lightVolume:voxelBudget",
    )
    force: bool = option(
        False,
        "re-bake every volume (default: volumes whose inputs hash, "
        "lightVolume:stats:inputsHash, is unchanged keep their results)",
        "bool",
        flag="--force",
    )
    cache: bool = option(
        True,
        "radiance cache for the indirect part (transport/radiance_cache.py), one per volume of 27 voxels or "
        "more, built from that volume alone (pipeline/caches.py): a voxel ray that hits a surface "
        "takes direct light there plus cached indirect light; off: whole paths from every voxel ray's hit "
        "(unbiased, slower to a given error)",
        "bool",
        flag="--no-cache",
        numbers=True,
        technique=True,
    )
    mis: bool = option(
        True,
        "multiple importance sampling of light samples against the paths' own emitter hits (off: light "
        "sampling alone where a light can be sampled; also unbiased, noisier near large emitters)",
        "bool",
        flag="--no-mis",
        numbers=True,
        technique=True,
    )
    nee_alone: bool = option(
        True,
        "after a cache hit, light sampling alone for the hit's direct light (no continuation ray) where "
        "every light is sampled by solid angle or by its map (off: light sampling plus one more segment, "
        "MIS between them)",
        "bool",
        flag="--no-nee-alone",
        numbers=True,
        technique=True,
    )
    spherical_rect_min_solid_angle: float = option(
        SPHERICAL_RECT_MIN_SOLID_ANGLE,
        "rect lights subtending at least this solid angle are sampled by solid "
        "angle (spherical rectangles), smaller ones by area",
        "float",
        unit="sr",
        minimum=0.0,
        flag="--spherical-rect-min-solid-angle",
        metavar="SR",
        numbers=True,
        technique=True,
    )


def spec_of(name: str) -> Spec:
    """The table's Spec of option `name`."""
    return _SPECS[name]


_SPECS: dict[str, Spec] = {f.name: f.metadata["spec"] for f in fields(BakeOptions)}
NAMES = tuple(_SPECS)
NUMBERS = tuple(n for n, s in _SPECS.items() if s.numbers)  # options that change the numbers
TECHNIQUES = tuple(n for n, s in _SPECS.items() if s.technique)


def _check_value(name: str, spec: Spec, value: object) -> None:
    if value is None and spec.optional:
        return
    if spec.kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise BakeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
        return
    if spec.kind == "choice":
        if not isinstance(value, str) or value not in spec.choices:
            raise BakeError(f"{name} must be one of {', '.join(spec.choices)}, got {type(value).__name__} {value!r}")
        return
    if spec.kind == "scheduler":
        if not (isinstance(value, str) and value.strip()) and not callable(getattr(value, "submit", None)):
            raise BakeError(
                f"{name} must be an address string, 'local:N' or a distributed.Client, got "
                f"{type(value).__name__} {value!r}"
            )
        return
    numeric = (int, np.integer) if spec.kind == "int" else (int, float, np.integer, np.floating)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numeric):
        want = "a whole number" if spec.kind == "int" else "a number"
        raise BakeError(f"{name} must be {want}, got {type(value).__name__} {value!r}")
    number = float(value)
    if spec.kind == "float" and not math.isfinite(number):
        raise BakeError(f"{name} must be finite, got {value!r}")
    lo, hi = spec.minimum, spec.maximum
    if lo is not None and (number <= lo if spec.exclusive else number < lo):
        raise BakeError(f"{name} must be {'>' if spec.exclusive else '>='} {lo}, got {value!r}")
    if hi is not None and number > hi:
        raise BakeError(f"{name} must be <= {hi}, got {value!r}")


def check_options(opts: BakeOptions) -> None:
    """BakeError naming the option for a wrong type or a value out of range."""
    if not isinstance(opts, BakeOptions):
        raise BakeError(f"options must be a usdlightvol.BakeOptions, got {type(opts).__name__}")
    for name, spec in _SPECS.items():
        _check_value(name, spec, getattr(opts, name))


def merge_options(options: BakeOptions | None, kwargs: dict[str, Any]) -> BakeOptions:
    """options= or keywords, never both; unknown keywords and wrong types are BakeErrors."""
    unknown = sorted(set(kwargs) - set(_SPECS))
    if unknown:
        raise BakeError(f"unknown bake option {unknown[0]!r}; options are {', '.join(sorted(_SPECS))}")
    if options is not None and kwargs:
        raise BakeError(
            f"options given twice: options= and {', '.join(sorted(kwargs))}=; pass one or the other "
            "(dataclasses.replace(options, ...) makes a changed copy)"
        )
    opts = BakeOptions(**kwargs) if options is None else options
    check_options(opts)
    return opts


def numbers_record(opts: BakeOptions) -> dict[str, object]:
    """The options that change the numbers, by name (the inputs hash's settings, --json, stats)."""
    return {n: getattr(opts, n) for n in NUMBERS}


def record_text(numbers: dict[str, object]) -> str:
    """'samples=256 seed=0 ... mis=on': the options that changed the numbers, as authored in
    lightVolume:stats:options."""

    def text(v: object) -> str:
        if isinstance(v, (bool, np.bool_)):
            return "on" if v else "off"
        return "none" if v is None else f"{v:g}" if isinstance(v, float) else str(v)

    return " ".join(f"{n}={text(v)}" for n, v in numbers.items())


# -- the command line ---------------------------------------------------------------------------
def cli_arguments(
    parser: Any,
    parse_int: Callable[[Any, Any], Callable[[str], int]],
    parse_float: Callable[[Any, bool], Callable[[str], float]],
) -> None:
    """Declare every option that has a flag on an argparse parser (technique switches in a group
    of their own); values not given on the command line are left out of the namespace
    (argparse.SUPPRESS), so the table's defaults apply."""
    import argparse

    techniques = parser.add_argument_group(
        "techniques",
        "for measurement: the defaults are the best known; each changes the numbers and is part of the inputs hash",
    )
    for name, spec in _SPECS.items():
        if spec.flag is None:
            continue
        add = (techniques if spec.technique else parser).add_argument
        default = _DEFAULTS[name]
        text = spec.help if not (spec.kind == "bool" and default) else "turn off: " + spec.help
        common: dict[str, Any] = dict(dest=name, default=argparse.SUPPRESS, help=text.replace("%", "%%"))
        if spec.kind == "bool":
            add(spec.flag, action="store_false" if default else "store_true", **common)
        elif spec.kind == "int":
            add(spec.flag, type=parse_int(spec.minimum, spec.maximum), metavar=spec.metavar, **common)
        elif spec.kind == "float":
            add(spec.flag, type=parse_float(spec.minimum, spec.exclusive), metavar=spec.metavar, **common)
        elif spec.kind == "choice":
            add(spec.flag, choices=spec.choices, metavar="|".join(spec.choices), **common)
        else:
            add(spec.flag, metavar=spec.metavar, **common)


def from_cli(namespace: object) -> BakeOptions:
    """BakeOptions from a namespace filled by the arguments `cli_arguments` declared."""
    given = {n: getattr(namespace, n) for n in _SPECS if hasattr(namespace, n)}
    return BakeOptions(**given)


_DEFAULTS: dict[str, Any] = {f.name: f.default for f in fields(BakeOptions)}


def replace(opts: BakeOptions, **changes: Any) -> BakeOptions:
    """A changed copy (dataclasses.replace), checked."""
    new = dataclasses.replace(opts, **changes)
    check_options(new)
    return new
