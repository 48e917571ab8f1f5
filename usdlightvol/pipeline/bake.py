"""The bake: stage -> scene -> trace -> integrate -> store (VDB + atlas) -> write back.

bake("in.usda")                    author into in.usda's root layer (atomically)
bake("in.usda", output="out.usda") new layer sublayering in.usda, holding only the bake
bake(stage)                        a live Usd.Stage (DCC hook): author into its edit
                                   target in memory; data files beside that layer
bake(stage, data_dir="cache/")     the same for a stage with no file on disk
bake(stage, output="lit.usda")     a new layer: sublayers the stage's file, or holds the
                                   flattened stage when it has unsaved / in-memory layers
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
import time as _time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from usdlightvol.errors import BakeCancelled, BakeError
from usdlightvol.options import (  # noqa: F401
    DEFAULT_MAX_SAMPLES,
    DEFAULT_ROUND_SAMPLES,
    DEFAULT_SAMPLES,
    DEFAULT_TARGET_ERROR,
    MAX_SAMPLES_PER_ROUND,
    MAX_THREADS,
    USD_LAYER_SUFFIXES,
    BakeOptions,
    check_options,
    record_text,
)
from usdlightvol.options import doc_field as _field
from usdlightvol.options import documented as _documented
from usdlightvol.options import merge_options as _merge_options
from usdlightvol.pipeline import engines, rebake, shadowmask, workunits
from usdlightvol.pipeline.assembly import Assembly, Recipe
from usdlightvol.runtime import pointlights
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import pack, shadowatlas, slots, vdb
from usdlightvol.transport import validity
from usdlightvol.transport.integrator import replicate_split
from usdlightvol.usd import schema
from usdlightvol.usd.inputs import check_stage as check_inputs
from usdlightvol.usd.inputs import volume_settings
from usdlightvol.usd.stage import open_stage
from usdlightvol.usd.volumes import slug
from usdlightvol.usd.writeback import (
    AtomicFiles,
    author_volume,
    check_replaceable,
    output_lock,
    relative_asset,
    volume_values,
)
from usdlightvol.views import guides

log = logging.getLogger("usdlightvol")


ProgressCallback = Callable[[float, str], None]


@_documented
@dataclass
class VolumeStats:
    """One volume's result."""

    path: str = _field(doc="Prim path of the volume.")
    resolution: tuple[int, int, int] = _field(doc="Voxels per local axis (x, y, z).")
    voxels: int = _field(doc="Voxel count.")
    rays: int = _field(doc="Rays traced for it (closest-hit and shadow rays).")
    seconds: float = _field(
        doc="Seconds spent tracing it: the wall seconds of its work units, summed (units "
        "on several threads or workers overlap)."
    )
    invalid: int = _field(doc="Voxels found inside geometry and filled from valid neighbours.")
    mean_L0: list[float] = _field(doc="Mean L0 over its voxels (RGB, radiance units of the stage's lights).")
    baked: bool = _field(doc="False when lightVolume:bake is false and earlier results were kept.")
    vdb_file: str = _field("", "Its OpenVDB file (absolute path when baked now, the authored asset path when kept).")
    samples: float = _field(0.0, "Mean direction samples per traced voxel.")
    error_L0: float = _field(0.0, "Estimated relative RMS error of L0 (see ProbeResult.summary_error).")
    error_L1: float = _field(0.0, "Estimated relative RMS error of L1, relative to the mean L0.")
    reason: str = _field(
        "",
        "Why it was baked or kept: 'no earlier bake', 'changed: lights, ...', 'forced', "
        "'unchanged' (kept), 'lightVolume:bake is false' (kept).",
    )


@_documented
@dataclass
class BakeResult:
    """What a bake wrote and what it cost."""

    layer: str = _field(doc="The layer that holds the results: a file path, or a live stage's edit target identifier.")
    atlas_file: str = _field(doc="Absolute path of the packed atlas (.exr).")
    volumes: list[VolumeStats] = _field(doc="Per volume statistics, in stage order.")
    rays: int = _field(doc="Rays traced in total.")
    seconds: float = _field(doc="Wall seconds of the whole bake.")
    trace_seconds: float = _field(doc="Wall seconds spent tracing.")
    lights: int = _field(doc="UsdLux lights baked (runtime point-light volumes not counted).")
    triangles: int = _field(doc="Triangles in the traced scene.")
    warnings: list[str] = _field(factory=list, doc="One line each: problems that did not stop the bake.")
    point_lights: list[str] = _field(
        factory=list, doc="Prim paths of the lights packed for run time (PointLightVolumeAPI)."
    )
    samples: int = _field(
        0,
        "Direction samples per voxel and round actually used (options.samples rounded "
        "up to a multiple of the sampler's replicates).",
    )
    atlas_fill: float = _field(0.0, "Fill ratio of the atlas: island texels / atlas texels.")
    approximations: list[str] = _field(
        factory=list,
        doc="One line each, with counts: what the scene read approximated or ignored (shaders, textures, subdivision).",
    )
    cache: object = _field(
        None,
        "The radiance cache's cache.CacheStats (cells, rays, seconds, bake lookups "
        "found / missed), None when the bake used none.",
    )
    options: dict = _field(
        factory=dict,
        doc="The options that change the numbers, as the bake used them "
        "(options.NUMBERS: samples rounded, the cache off with max_depth, "
        "the technique switches), as in the inputs hash.",
    )

    @property
    def voxels(self) -> int:
        """Voxels baked now (kept volumes not counted)."""
        return sum(v.voxels for v in self.volumes if v.baked)

    @property
    def rays_per_second(self) -> float:
        """Rays per wall second of tracing."""
        return self.rays / self.trace_seconds if self.trace_seconds > 0 else 0.0


def _asset(st: Usd.Stage, prim_path: str, name: str):
    """The resolved asset authored at prim_path.name, or None."""
    attr = st.GetPrimAtPath(prim_path).GetAttribute(name)
    value = attr.Get() if attr else None
    return value if isinstance(value, Sdf.AssetPath) and value.resolvedPath else None


def _vdb_names(paths: list[str]) -> dict[str, str]:
    """A file-name part per volume prim path; paths whose slugs collide get a short hash."""
    slugs = [slug(p) for p in paths]
    return {
        p: s if slugs.count(s) == 1 else f"{s}-{hashlib.sha1(p.encode()).hexdigest()[:6]}" for p, s in zip(paths, slugs)
    }


def _existing(prim: Usd.Prim, volume) -> tuple[np.ndarray, np.ndarray] | None:
    """Results of an earlier bake of a volume with lightVolume:bake = false."""
    attr = prim.GetAttribute(schema.VDB_FILE)
    asset = attr.Get() if attr else None
    if not isinstance(asset, Sdf.AssetPath) or not asset.resolvedPath:
        return None
    try:
        data = vdb.read(asset.resolvedPath)
    except (RuntimeError, KeyError, OSError, ValueError) as e:
        raise BakeError(f"{prim.GetPath()}: cannot read its earlier results {asset.resolvedPath}: {e}") from None
    return data["L0"].astype(np.float64), data["L1"].astype(np.float64), tuple(data["resolution"])


def _check_arguments(stage, output, data_dir, progress, cancel) -> None:
    if not isinstance(stage, (Usd.Stage, str, os.PathLike)):
        raise BakeError(f"stage must be a Usd.Stage or a file path, got {type(stage).__name__}")
    for name, value in (("output", output), ("data_dir", data_dir)):
        if value is not None and not isinstance(value, (str, os.PathLike)):
            raise BakeError(f"{name} must be a file path (str or os.PathLike) or None, got {type(value).__name__}")
        if value is not None and not os.fspath(value):
            raise BakeError(f"{name} must not be empty")
    if progress is not None and not callable(progress):
        raise BakeError(f"progress must be a callable (fraction, status), got {type(progress).__name__}")
    if cancel is not None and not callable(getattr(cancel, "is_set", None)):
        raise BakeError(f"cancel must be a threading.Event (an object with is_set()), got {type(cancel).__name__}")


def _check_output_name(output: Path) -> None:
    if output.suffix.lower() not in USD_LAYER_SUFFIXES:
        raise BakeError(
            f"{output}: the output must be a USD layer named .usda, .usdc or .usd "
            f"(got {output.suffix or 'no extension'})"
        )


def _check_in_place(layer_path: Path) -> None:
    """An input layer authored in place must be in a format USD writes, and writable."""
    fmt = Sdf.FileFormat.FindByExtension(layer_path.suffix.lstrip(".")) if layer_path.suffix else None
    if fmt is None or not fmt.SupportsWriting() or layer_path.suffix.lower() not in USD_LAYER_SUFFIXES:
        raise BakeError(
            f"{layer_path}: USD cannot write {layer_path.suffix or 'this'} layers in place; bake into "
            "a new layer with -o OUT.usda (output=)"
        )
    check_replaceable(layer_path, "input layer")


def _check_folder(folder: Path, what: str) -> None:
    if not folder.is_dir():
        raise BakeError(f"{folder}: {what} does not exist")
    if not os.access(folder, os.W_OK):
        raise BakeError(f"{folder}: {what} is not writable")


@dataclass
class _Destination:
    """Where a bake's results go."""

    layer: Path | None  # the layer file written (None: authored in memory only)
    data_dir: Path  # where the VDBs and the atlas go
    anchor: Path | None  # folder asset paths are relative to (None: absolute paths)
    stem: str  # file-name prefix of the data files
    mode: str  # "in-place", "sublayer", "flatten" or "live"


def _destination(st: Usd.Stage, live: bool, in_path: str, output, data_dir) -> _Destination:
    data = Path(data_dir).resolve() if data_dir is not None else None
    if output is not None:
        out = Path(output).resolve()
        check_replaceable(out)
        _check_output_name(out)
        used = {Path(l.realPath).resolve() for l in st.GetUsedLayers() if l.realPath}
        if out in used:
            raise BakeError(
                f"{out}: the output is a layer of the input stage; omit -o to author into the input, or name a new file"
            )
        dirty = live and (not in_path or any(l.dirty for l in st.GetLayerStack(includeSessionLayers=True)))
        mode = "flatten" if dirty else "sublayer"
        return _Destination(out, data or out.parent, out.parent, out.stem, mode)
    if live:
        target = st.GetEditTarget().GetLayer()
        if not target.GetFileFormat().SupportsEditing():
            raise BakeError(
                f"{target.identifier}: the edit target's format cannot be edited; set another edit "
                "target layer, or pass output="
            )
        if target.realPath:
            where = Path(target.realPath).resolve().parent
            return _Destination(None, data or where, where, Path(target.realPath).stem, "live")
        if data is None:
            raise BakeError(
                f"{target.identifier}: the edit target is not a file on disk; pass data_dir= (a folder "
                "for the VDB and atlas files) or output= (a new layer holding the stage and the bake)"
            )
        name = Path(st.GetRootLayer().realPath or "").stem or "stage"
        return _Destination(None, data, None, name, "live")
    layer = Path(in_path).resolve()
    _check_in_place(layer)
    return _Destination(layer, data or layer.parent, layer.parent, layer.stem, "in-place")


class _Stopped(BaseException):
    """Raised inside the tracing threads to stop them (cancel, Ctrl-C, SIGTERM)."""


def bake(
    stage: Usd.Stage | str | os.PathLike,
    output: str | os.PathLike | None = None,
    options: BakeOptions | None = None,
    *,
    data_dir: str | os.PathLike | None = None,
    progress: ProgressCallback | None = None,
    cancel: threading.Event | None = None,
    **kwargs,
) -> BakeResult:
    """Bake every LightVolumeAPI prim of a stage into VDB files, one EXR atlas and USD attributes.

    stage     a file path, or a live Usd.Stage (a DCC's session stage, saved or not)
    output    None: a path is authored in place (its root layer, atomically); a live stage
              is authored into its current edit target, in memory (the caller saves).
              A path (.usda, .usdc, .usd): a new layer that sublayers the input and holds
              only the bake; for a live stage with unsaved or anonymous layers it holds the
              flattened stage and the bake (an in-memory layer cannot be sublayered).
    options   a BakeOptions, or its fields as keywords (samples=512, ...), not both.
    data_dir  folder for the VDB and atlas files (default: beside the layer written; a live
              stage whose edit target is not on disk needs it, or output=).
    progress  progress(fraction, status) with fraction in [0, 1], called from the calling
              thread about ten times a second while tracing, and at each step.
    cancel    a threading.Event; once set, the bake stops within one chunk of work and raises
              BakeCancelled, leaving files and the stage exactly as before (as Ctrl-C does).

    Returns a BakeResult; raises BakeError (one line naming the file, prim or argument) for
    bad input.  Never moves, renames or deletes anything but its own outputs."""
    opts = _merge_options(options, kwargs)
    _check_arguments(stage, output, data_dir, progress, cancel)
    t_start = _time.perf_counter()
    live = isinstance(stage, Usd.Stage)
    if live:
        in_path = stage.GetRootLayer().realPath
        st = stage
    else:
        in_path = os.fspath(stage)
        if output is None and Path(in_path).is_file():
            _check_in_place(Path(in_path).resolve())  # before any work
        st = open_stage(in_path, strict=opts.strict)
    dest = _destination(st, live, in_path, output, data_dir)
    _check_folder(dest.data_dir, "data folder" if data_dir is not None else "output folder")
    if dest.layer is not None:
        _check_folder(dest.layer.parent, "output folder")
    lock_path = dest.layer or dest.data_dir / f"{dest.stem}.lightvolumes.exr"
    with output_lock(lock_path):
        return _bake_locked(st, in_path, dest, opts, progress, cancel, t_start)


def _bake_locked(
    st: Usd.Stage,
    in_path: str,
    dest: _Destination,
    opts: BakeOptions,
    progress: ProgressCallback | None,
    cancel: threading.Event | None,
    t_start: float,
) -> BakeResult:
    """The bake proper, with the output locked: check, read, trace, store."""

    def report(fraction: float, status: str) -> None:
        if cancel is not None and cancel.is_set():
            raise BakeCancelled("bake cancelled; nothing was written and the stage is as it was")
        if progress is not None:
            progress(float(min(max(fraction, 0.0), 1.0)), status)

    report(0.0, "reading the stage")
    timecode = Usd.TimeCode.Default() if opts.time is None else Usd.TimeCode(opts.time)
    check_inputs(st, timecode)
    scene = read_scene(st, timecode, strict=opts.strict, subdiv_level=opts.subdiv_level)
    for line in scene.approximations:  # once per bake, with counts
        log.warning(f"approximated: {line}")
    packed = pointlights.pack_stage(st, timecode)  # runtime lights: never baked
    for line in slots.assign_lights(packed):  # baked-shadow slots 0-3
        _warn(scene.warnings, line)
    name = in_path or st.GetRootLayer().identifier
    if not scene.volumes:
        raise BakeError(f"{name}: no prim has LightVolumeAPI; nothing to bake")
    if not scene.lights and not np.any(scene.emission > 0) and not packed:
        _warn(scene.warnings, f"{name}: no lights and no emissive geometry: all volumes bake to zero")

    # sampling: by default adaptive to DEFAULT_TARGET_ERROR in rounds; --samples N is a fixed count.
    # The one assembly (scene -> tracer -> integrator -> cache) builds nothing until it is used.
    auto = opts.samples is None
    recipe = Recipe.from_options(opts)
    asm = Assembly(scene, recipe, opts.threads)
    samples = recipe.samples_used
    adaptive = recipe.adaptive
    # incremental: volumes whose inputs hash is unchanged keep their earlier results
    hashes = rebake.volume_hashes(scene, recipe.numbers(opts), rebake.anchor_of(st, in_path))
    reasons: dict[str, str] = {}
    earlier = rebake.earlier_stage(st, dest.mode, dest.layer)  # -o: the earlier output layer
    kept_from: dict[str, Usd.Stage] = {}
    for v in scene.volumes:
        if v.bake:
            v.bake, reasons[v.path] = rebake.decide(earlier.GetPrimAtPath(v.path), hashes[v.path], opts.force)
            if not v.bake:
                kept_from[v.path] = earlier
        else:
            reasons[v.path] = "lightVolume:bake is false"

    # every file this bake will replace, checked before the tracing (folders, read-only files)
    planned = _vdb_names([v.path for v in scene.volumes])
    check_replaceable(dest.data_dir / f"{dest.stem}.lightvolumes.exr")
    for v in scene.volumes:
        if v.bake:
            check_replaceable(dest.data_dir / f"{dest.stem}.{planned[v.path]}.vdb")

    if not auto and samples != opts.samples:
        _warn(
            scene.warnings,
            f"samples {opts.samples} rounded up to {samples} (a multiple of the "
            f"{replicate_split(samples)[0]} independent replicates the error estimate needs)",
        )
    deadline = None if opts.time_budget is None else _time.perf_counter() + opts.time_budget
    target = recipe.target_error
    target_error = target or None  # the error asked for (none with a time budget alone)
    max_samples = opts.max_samples or ((DEFAULT_MAX_SAMPLES if auto else 64 * samples) if adaptive else None)
    todo = [v for v in scene.volumes if v.bake]
    total = max(1, sum(v.voxel_count for v in todo))
    done = [0]
    if todo and recipe.cache and opts.scheduler is None:  # a cluster's workers build their own
        report(0.0, "building the radiance cache")
        _ = asm.integrator
    traced, trace_seconds = _trace_units(
        st,
        in_path,
        dest.mode in ("live", "flatten"),
        asm,
        opts,
        todo,
        done,
        total,
        report,
        cancel,
        dict(target_error=target, deadline=deadline, max_samples=max_samples),
    )

    stats: list[VolumeStats] = []
    baked: list[tuple] = []
    missed: list[str] = []
    for vol in scene.volumes:
        prim = kept_from.get(vol.path, st).GetPrimAtPath(vol.path)
        if not vol.bake:
            prev = _existing(prim, vol)
            if prev is None:
                _warn(scene.warnings, f"{vol.path}: lightVolume:bake is false but it has no earlier results; left out")
                continue
            L0, L1, res = prev
            vol.resolution = res
            baked.append((vol, L0, L1, np.ones(len(L0)), 0, 0.0, 0, False, None))
            continue
        got = traced[vol.path]
        res, dt = got.res, got.seconds
        valid = ~validity.invalid_mask(res.backface)
        L0 = res.L0
        L1 = res.L1
        if not valid.all():
            both = validity.fill_invalid(np.concatenate([L0, L1.reshape(-1, 9)], axis=1), valid, vol.resolution)
            L0, L1 = both[:, :3], both[:, 3:].reshape(-1, 3, 3)
        if not (np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))):
            raise BakeError(f"{vol.path}: the bake produced non-finite values (please report this scene)")
        if target_error is not None:
            miss = _missed(res, valid, target_error)
            if miss:
                missed.append(f"{vol.path} ({miss})")
        baked.append((vol, L0, L1, valid.astype(np.float64), got.rays, dt, int((~valid).sum()), True, res))
    if missed:
        _warn(
            scene.warnings,
            f"target error {target_error:g} not reached in {', '.join(missed)}; raise "
            "max_samples (--max-samples) or time_budget (--time-budget)",
        )
    if not baked:
        off = ", ".join(v.path for v in scene.volumes)
        raise BakeError(
            f"{name}: nothing to bake: every volume has lightVolume:bake = false and none has "
            f"earlier results ({off}); set lightVolume:bake = true on one"
        )
    masks = shadowmask.bake_masks(
        st,
        [v for v, *_ in baked],
        packed,
        lambda: asm.tracer,
        scene.origin,
        samples=opts.shadow_samples,
        seed=opts.seed,
        threads=opts.threads,
        time=timecode,
        progress=lambda status: report(0.999, status),
    )
    report(0.999, "writing files")

    settings = [volume_settings(st.GetPrimAtPath(v.path), timecode) for v, *_ in baked]
    atlas = pack.build(
        [
            (v.path, v.resolution, L0, L1, s, pack.dering_token(s, opts.dering))
            for (v, L0, L1, *_), s in zip(baked, settings)
        ]
    )
    atlas, mask_uvw = shadowatlas.add_islands(
        atlas,
        [
            (m.resolution, shadowatlas.blur(m.values, m.resolution) if opts.shadow_blur else m.values)
            for m in masks.values()
        ],
    )
    shadows = (masks, dict(zip(masks, mask_uvw)))
    scene.warnings.extend(f"{p}: values beyond the half-float range clamped in the atlas" for p in atlas.clamped)
    atlas_path = dest.data_dir / f"{dest.stem}.lightvolumes.exr"

    names = _vdb_names([v.path for v, *_ in baked])
    if dest.mode != "in-place":  # never overwrite data files that the input's own opinions point at
        inputs = {
            Path(a.resolvedPath).resolve()
            for v in scene.volumes
            for a in (_asset(st, v.path, schema.VDB_FILE), _asset(st, v.path, schema.ATLAS_FILE))
            if a
        }
        mine = {atlas_path.resolve()} | {(dest.data_dir / f"{dest.stem}.{n}.vdb").resolve() for n in names.values()}
        clash = inputs & mine if dest.mode != "live" else set()
        if clash:
            raise BakeError(f"{sorted(clash)[0]}: the input stage uses this file; choose another output name")
    target = st.GetEditTarget().GetLayer() if dest.mode == "live" else None
    snapshot = None
    if target is not None:
        snapshot = Sdf.Layer.CreateAnonymous(".usda")
        snapshot.TransferContent(target)
    try:
        _store(
            st,
            scene,
            baked,
            atlas,
            atlas_path,
            dest,
            in_path,
            opts,
            stats,
            packed,
            names,
            report,
            shadows,
            hashes,
            kept_from,
            recipe.numbers(opts),
        )
    except BaseException:
        if dest.mode == "in-place":
            st.GetRootLayer().Reload(force=True)  # drop what was authored in memory
        if snapshot is not None:
            target.TransferContent(snapshot)  # the live stage's layer as it was
        raise
    for s in stats:
        s.reason = reasons.get(s.path, "")
    report(1.0, "done")
    layer_name = str(dest.layer) if dest.layer is not None else target.identifier
    return BakeResult(
        layer_name,
        str(atlas_path),
        stats,
        sum(a.rays for a in traced.values()),
        _time.perf_counter() - t_start,
        trace_seconds,
        len(scene.lights),
        len(scene.triangles),
        scene.warnings,
        [p.path for p in packed],
        samples,
        atlas.fill_ratio,
        list(scene.approximations),
        cache=asm.built_cache.stats if asm.built_cache is not None else None,
        options=recipe.numbers(opts),
    )


def _trace_units(
    st, in_path, live: bool, asm: Assembly, opts: BakeOptions, todo, done, total, report, cancel, adaptive_args: dict
) -> tuple[dict, float]:
    """Trace the volumes to bake as work units (workunits.py) on the chosen engine
    (engines.py): (path -> VolumeResults, wall seconds of the tracing, engine start-up such
    as a LocalCluster's not counted)."""
    if not todo:
        return {}, 0.0
    scene, recipe = asm.scene, asm.recipe
    samples = recipe.samples_used
    if opts.scheduler is None:
        engine = engines.local_engine(asm, opts.threads or os.cpu_count() or 1, todo)
        where = ""
    else:
        key, payload = engines.stage_source(st, in_path, live, opts.strict)
        engine = engines.DaskEngine(opts.scheduler, key, payload, recipe, engines.scene_check_digest(scene))
        where = " on the cluster"
    units = workunits.plan_units(
        todo, samples, recipe.adaptive, engine.unit_paths(sum(v.voxel_count for v in todo) * samples)
    )
    ends = np.cumsum([v.voxel_count for v in todo])

    def status() -> str:  # the volume the voxels done so far have reached (stage order)
        i = min(int(np.searchsorted(ends, done[0], side="right")), len(todo) - 1)
        return f"tracing {todo[i].path} ({i + 1} of {len(todo)}){where}"

    t0 = _time.perf_counter()
    try:
        traced = _traced(
            lambda tick: engine.trace(units, {v.path: v for v in todo}, tick, **adaptive_args),
            lambda: report(min(done[0] / total, 0.999), status()),
            done,
            cancel,
        )
        if engine.restarts:
            _warn(
                scene.warnings,
                f"{engine.restarts} worker(s) lost during the bake; their work units ran again "
                "elsewhere (results do not depend on where a unit runs)",
            )
        return traced, _time.perf_counter() - t0
    finally:
        engine.close()


def _warn(warnings: list[str], msg: str) -> None:
    warnings.append(msg)
    log.warning(msg)


def _missed(res, valid: np.ndarray, target: float) -> str:
    """'k of n voxels, worst e' for the traced valid voxels above the target error ('' if none)."""
    traced = valid & (res.samples > 0)
    err = res.error()[traced]
    bad = err > target
    if not bad.any():
        return ""
    worst = float(err.max())
    return f"{int(bad.sum())} of {int(traced.sum())} voxels, worst {worst:.3g}"


def _traced(
    run: Callable[[Callable[[int], None]], object],
    report: Callable[[], None],
    done: list[int],
    cancel: threading.Event | None,
):
    """run(tick) in a worker thread while this thread reports progress and watches `cancel`.

    tick(n) (from the tracing threads, before and after each chunk) counts voxel passes and
    raises _Stopped once a stop is asked for: cancel set, a progress callback that raised, or
    KeyboardInterrupt / SystemExit here (Ctrl-C, SIGTERM).  The worker is always joined before
    this returns or raises, so nothing keeps writing afterwards."""
    stop = threading.Event()
    lock = threading.Lock()
    box: dict = {}

    def tick(n: int) -> None:
        if stop.is_set() or (cancel is not None and cancel.is_set()):
            raise _Stopped()
        with lock:
            done[0] += n

    def work() -> None:
        try:
            box["result"] = run(tick)
        except BaseException as e:  # handed to the calling thread
            box["error"] = e

    report()  # at least once before and once after, however fast the work
    worker = threading.Thread(target=work, name="usdlightvol-bake", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.1)
            report()
    except BaseException:
        stop.set()
        while worker.is_alive():
            worker.join(0.1)
        raise
    error = box.get("error")
    if isinstance(error, _Stopped):
        report()  # raises BakeCancelled when cancel is set
        raise BakeCancelled("bake stopped; nothing was written and the stage is as it was")
    if error is not None:
        raise error
    return box["result"]


def _asset_path(path: Path, anchor: Path | None) -> str:
    """An asset path to a file written: relative to the authoring layer's folder, or absolute
    when that layer is not on disk (a relative path could not be resolved)."""
    return str(Path(path).resolve()) if anchor is None else relative_asset(path, anchor)


def _store(
    st,
    scene,
    baked,
    atlas,
    atlas_path,
    dest: _Destination,
    in_path,
    opts,
    stats,
    packed,
    names,
    report,
    shadows=({}, {}),
    hashes=None,
    kept_from=None,
    numbers=None,
):
    """Write the atlas, the VDBs and the layer through temporary files; rename at the end."""
    with AtomicFiles() as files:
        atlas_io.write(files.reserve(atlas_path), atlas)
        if dest.mode == "live":
            layer = st.GetEditTarget().GetLayer()
        elif dest.mode == "in-place":
            layer = st.GetRootLayer()
        elif dest.mode == "flatten":
            layer = st.Flatten()
        else:
            layer = Sdf.Layer.CreateAnonymous(".usda")
            layer.subLayerPaths.append(relative_asset(in_path, dest.anchor))
            root = st.GetRootLayer()
            layer.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(st))
            layer.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(st))
            if root.defaultPrim:
                layer.defaultPrim = root.defaultPrim
        anchor = dest.anchor
        with Sdf.ChangeBlock():
            for (vol, L0, L1, valid, rays, secs, invalid, fresh, res), entry, dering in zip(
                baked, atlas.entries, atlas.dering
            ):
                vdb_path = dest.data_dir / f"{dest.stem}.{names[vol.path]}.vdb"
                traced = res.samples[res.samples > 0] if res is not None else np.zeros(0)
                samples = float(traced.mean()) if len(traced) else 0.0  # over the voxels traced
                error = res.summary_error(valid > 0) if res is not None else (0.0, 0.0)
                if fresh:
                    vdb.write(
                        files.reserve(vdb_path),
                        vol,
                        L0,
                        L1,
                        valid,
                        {
                            "samples": int(round(samples)),
                            "seed": opts.seed,
                            "rays": str(rays),
                            "estimatedErrorL0": error[0],
                            "estimatedErrorL1": error[1],
                        },
                        res.se_L0,
                        res.se_L1,
                        shadow=shadows[0].get(vol.path),
                    )
                    vdb_asset = _asset_path(vdb_path, anchor)
                else:  # kept results: re-point at the existing file from the layer written
                    src = (kept_from or {}).get(vol.path, st)
                    kept = src.GetPrimAtPath(vol.path).GetAttribute(schema.VDB_FILE).Get().resolvedPath
                    vdb_asset = _asset_path(Path(kept), anchor)
                values = volume_values(
                    world=vol.world,
                    resolution=vol.resolution,
                    atlas_asset=_asset_path(atlas_path, anchor),
                    vdb_asset=vdb_asset,
                    uvw=entry,
                    samples=int(round(samples)),
                    rays=rays,
                    seconds=secs,
                    invalid=invalid,
                    mean_l0=L0.mean(axis=0),
                    error=error,
                )
                values[schema.ATLAS_DERING] = (Sdf.ValueTypeNames.Token, dering)
                if fresh:
                    values[schema.STAT_OPTIONS] = (Sdf.ValueTypeNames.String, record_text(numbers))
                if hashes and vol.path in hashes:
                    values[rebake.INPUTS_HASH] = (Sdf.ValueTypeNames.String, hashes[vol.path].text())
                if not fresh:
                    values = {
                        k: v
                        for k, v in values.items()
                        if k
                        in (schema.UVW_MIN, schema.UVW_SCALE, schema.ATLAS_FILE, schema.VDB_FILE, schema.ATLAS_DERING)
                    }
                if not fresh and src is not st:  # kept from the earlier output layer: carry its opinions over
                    Sdf.CreatePrimInLayer(layer, Sdf.Path(vol.path))
                    Sdf.CopySpec(src.GetRootLayer(), Sdf.Path(vol.path), layer, Sdf.Path(vol.path))
                if vol.path in shadows[1]:
                    values.update(
                        shadowatlas.volume_values(
                            shadows[0][vol.path].resolution, shadows[1][vol.path], blur=opts.shadow_blur
                        )
                    )
                else:
                    shadowatlas.clear(layer, vol.path)
                author_volume(layer, vol.path, values)
                if fresh:
                    guides.author_guides(
                        layer, vol.path, vol.resolution, L0, valid, vdb_asset, probes=opts.probes, world=vol.world
                    )
                else:
                    guides.author_guides_from_vdb(layer, vol.path, kept, vdb_asset, probes=opts.probes, world=vol.world)
                stats.append(
                    VolumeStats(
                        vol.path,
                        tuple(vol.resolution),
                        vol.voxel_count,
                        rays,
                        secs,
                        invalid,
                        [float(x) for x in L0.mean(axis=0)],
                        fresh,
                        str(vdb_path) if fresh else vdb_asset,
                        samples,
                        error[0],
                        error[1],
                    )
                )
            for light in packed:
                pointlights.author(layer, light, light.path)
            pointlights.clear_stale(layer, {light.path for light in packed})
        report(0.999, "writing files")  # the last point where a cancel is honoured
        if dest.layer is not None:
            tmp = files.reserve(dest.layer)
            if not layer.Export(tmp):
                raise BakeError(f"{dest.layer}: cannot write layer")
    if dest.mode == "in-place":
        st.GetRootLayer().Reload(force=True)  # in memory == on disk again
