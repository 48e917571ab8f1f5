"""The bake: stage -> scene -> trace -> integrate -> store (VDB + atlas) -> write back.

The steps live beside this module: destination.py (where results go), assembly.py (scene ->
tracer -> integrator -> cache), rebake.py (what to keep), tracing.py (engines, progress,
cancel), results.py (per-volume values), commit.py (atomic writes).

bake("in.usda")                    author into in.usda's root layer (atomically)
bake("in.usda", output="out.usda") new layer sublayering in.usda, holding only the bake
bake(stage)                        a live Usd.Stage (DCC hook): author into its edit
                                   target in memory; data files beside that layer
bake(stage, data_dir="cache/")     the same for a stage with no file on disk
bake(stage, output="lit.usda")     a new layer: sublayers the stage's file, or holds the
                                   flattened stage when it has unsaved / in-memory layers
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import threading
import time as _time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pxr import Sdf, Usd

from usdlightvol.errors import BakeCancelled, BakeError
from usdlightvol.options import DEFAULT_MAX_SAMPLES, BakeOptions
from usdlightvol.options import merge_options as _merge_options
from usdlightvol.pipeline import commit, rebake, resolution, shadowmask, tracing
from usdlightvol.pipeline.assembly import Assembly, Recipe
from usdlightvol.pipeline.destination import Destination, check_folder, check_in_place, destination, vdb_names
from usdlightvol.pipeline.results import (
    BakedVolume,
    BakeResult,
    VolumeStats,
    black_volume,
    kept_volume,
    traced_volume,
    warn,
)
from usdlightvol.pipeline.workunits import Stopping
from usdlightvol.runtime import pointlights
from usdlightvol.scene.scene import Scene, read_scene
from usdlightvol.store import pack, shadowatlas, slots
from usdlightvol.transport.integrator import replicate_split
from usdlightvol.usd import schema
from usdlightvol.usd.inputs import check_stage as check_inputs
from usdlightvol.usd.inputs import volume_settings
from usdlightvol.usd.stage import check_path_name, open_stage
from usdlightvol.usd.writeback import output_lock

__all__ = ["bake", "BakeOptions", "BakeResult", "VolumeStats", "ProgressCallback"]

log = logging.getLogger("usdlightvol")

ProgressCallback = Callable[[float, str], None]


def _check_arguments(stage, output, data_dir, progress, cancel) -> None:
    if not isinstance(stage, (Usd.Stage, str, os.PathLike)):
        raise BakeError(f"stage must be a Usd.Stage or a file path, got {type(stage).__name__}")
    for name, value in (("output", output), ("data_dir", data_dir)):
        if value is not None and not isinstance(value, (str, os.PathLike)):
            raise BakeError(f"{name} must be a file path (str or os.PathLike) or None, got {type(value).__name__}")
        if value is not None and not os.fspath(value):
            raise BakeError(f"{name} must not be empty")
        if value is not None:
            check_path_name(value, "output" if name == "output" else "data folder")
    if isinstance(stage, (str, os.PathLike)):
        check_path_name(stage, "stage")
    if progress is not None and not callable(progress):
        raise BakeError(f"progress must be a callable (fraction, status), got {type(progress).__name__}")
    if cancel is not None and not callable(getattr(cancel, "is_set", None)):
        raise BakeError(f"cancel must be a threading.Event (an object with is_set()), got {type(cancel).__name__}")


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
    if isinstance(stage, Usd.Stage):
        in_path = stage.GetRootLayer().realPath
        st = stage
    else:
        in_path = os.fspath(stage)
        if output is None and Path(in_path).is_file():
            check_in_place(Path(in_path).resolve())  # before any work
        st = open_stage(in_path, strict=opts.strict)
    dest = destination(st, live, in_path, output, data_dir)
    check_folder(dest.data_dir, "data folder" if data_dir is not None else "output folder")
    if dest.layer is not None:
        check_folder(dest.layer.parent, "output folder")
    # the layer and the data files' common name (the atlas): a second bake of either waits for none
    with contextlib.ExitStack() as locks:
        for path in dict.fromkeys(p for p in (dest.layer, dest.atlas_path) if p is not None):
            locks.enter_context(output_lock(path))
        return _bake_locked(st, in_path, dest, opts, progress, cancel, t_start)


def _bake_locked(
    st: Usd.Stage,
    in_path: str,
    dest: Destination,
    opts: BakeOptions,
    progress: ProgressCallback | None,
    cancel: threading.Event | None,
    t_start: float,
) -> BakeResult:
    """The bake proper, with the output locked: read, decide, trace, store."""

    def report(fraction: float, status: str) -> None:
        if cancel is not None and cancel.is_set():
            raise BakeCancelled("bake cancelled; nothing was written and the stage is as it was")
        if progress is not None:
            progress(float(min(max(fraction, 0.0), 1.0)), status)

    report(0.0, "reading the stage")
    timecode = Usd.TimeCode.Default() if opts.time is None else Usd.TimeCode(opts.time)
    scene, packed = _read(st, in_path, opts, timecode)
    recipe = Recipe.from_options(opts)
    layouts, pilot_tracer = _lay_out(st, in_path, dest, opts, scene, recipe, report, cancel, timecode)
    # the one assembly (scene -> tracer -> integrator -> cache) builds nothing until it is used
    asm = Assembly(scene, recipe, opts.threads, tracer=pilot_tracer)
    hashes, reasons, kept_from = _decide(st, in_path, dest, opts, scene, recipe)
    dest.check_replaceable(scene.volumes)  # every file this bake will replace, before the tracing
    samples = recipe.samples_used
    if opts.samples is not None and samples != opts.samples:
        warn(
            scene.warnings,
            f"samples {opts.samples} rounded up to {samples} (a multiple of the "
            f"{replicate_split(samples)[0]} independent replicates the error estimate needs)",
        )
    todo = [v for v in scene.volumes if v.bake]
    if todo and recipe.cache and opts.scheduler is None and asm.cache is not None:  # a cluster's workers
        asm.cache.prebuild(todo, lambda status: report(0.0, status))  # build their own; these, before any fork
    traced, trace_seconds = tracing.trace_volumes(
        st, in_path, dest.mode in ("live", "flatten"), asm, opts, todo, report, cancel, _adaptive_args(opts, recipe)
    )
    volumes = _volumes(st, scene, traced, kept_from, recipe.target_error or None)
    if not volumes:
        off = ", ".join(v.path for v in scene.volumes)
        raise BakeError(
            f"{in_path or st.GetRootLayer().identifier}: nothing to bake: every volume has lightVolume:bake = "
            f"false and none has earlier results ({off}); set lightVolume:bake = true on one"
        )
    out = _outputs(st, dest, opts, asm, volumes, packed, timecode, report)
    out.hashes, out.kept_from, out.numbers = hashes, kept_from, recipe.numbers(opts)
    stats = _commit(st, in_path, dest, opts, out, report)
    for s in stats:
        s.reason = reasons.get(s.path, "")
    report(1.0, "done")
    layer_name = str(dest.layer) if dest.layer is not None else st.GetEditTarget().GetLayer().identifier
    return BakeResult(
        layer_name,
        str(dest.atlas_path),
        stats,
        sum(a.rays for a in traced.values()),
        _time.perf_counter() - t_start,
        trace_seconds,
        len(scene.lights),
        len(scene.triangles),
        scene.warnings,
        [p.path for p in packed],
        samples,
        out.atlas.fill_ratio,
        list(scene.approximations),
        cache=asm.cache_stats,
        options=out.numbers,
        layouts=[r.record() for r in layouts],
    )


def _read(st: Usd.Stage, in_path: str, opts: BakeOptions, timecode) -> tuple[Scene, list]:
    """The checked inputs: the scene the volumes need and the runtime point lights (slotted)."""
    check_inputs(st, timecode)
    scene = read_scene(st, timecode, strict=opts.strict, subdiv_level=opts.subdiv_level)
    for line in scene.approximations:  # once per bake, with counts
        log.warning(f"approximated: {line}")
    packed = pointlights.pack_stage(st, timecode)  # runtime lights: never baked
    for line in slots.assign_lights(packed):  # baked-shadow slots 0-3
        warn(scene.warnings, line)
    name = in_path or st.GetRootLayer().identifier
    if not scene.volumes:
        raise BakeError(f"{name}: no prim has LightVolumeAPI; nothing to bake")
    if not scene.lights and not np.any(scene.emission > 0) and not packed:
        warn(scene.warnings, f"{name}: no lights and no emissive geometry: all volumes bake to zero")
    return scene, packed


def _lay_out(st, in_path, dest: Destination, opts: BakeOptions, scene: Scene, recipe: Recipe, report, cancel, timecode):
    """resolution.refine on the volumes laid out by the lighting (their resolutionMode or the
    bake's override; additive volumes stay uniform), the pilot traced in this process (never on
    a farm: it is short); an earlier bake's layout is used again, without a pilot, when its key
    (the volume's inputs hash as read, the budget and target, the pilot's settings) is the same
    (unless forced).  Returns ([resolution.Refined], the pilot's tracer or None)."""
    wanted = [v for v in scene.volumes if v.laid_out(opts.resolution_mode)]
    if not wanted:  # the common case: no settings read, no hashes
        return [], None
    additive = {v.path for v in wanted if volume_settings(st.GetPrimAtPath(v.path), timecode)[schema.ADDITIVE]}
    if opts.resolution_mode == "lighting" and additive:
        warn(scene.warnings, f"resolution_mode lighting: additive volumes stay uniform ({', '.join(sorted(additive))})")
    local = dataclasses.replace(opts, scheduler=None)

    def trace(asm: Assembly, vols, stopping):
        return tracing.trace_volumes(
            st, in_path, False, asm, local, vols, lambda f, s: report(0.0, f"pilot: {s}"), cancel, stopping
        )[0]

    laid = [v for v in wanted if v.path not in additive]
    keys: dict[str, str] = {}
    earlier: dict[str, str | None] = {}
    if laid:
        hashes = rebake.volume_hashes(scene, recipe.numbers(opts), rebake.anchor_of(st, in_path))
        before = rebake.earlier_stage(st, dest.mode, dest.layer)
        for v in laid:
            keys[v.path] = resolution.layout_key(hashes[v.path].text(), v.budget_voxels(opts.voxel_budget), v.target)
            prim = before.GetPrimAtPath(v.path)
            attr = prim.GetAttribute(resolution.LAYOUT_RECORD) if prim and not opts.force else None
            earlier[v.path] = attr.Get() if attr else None
    done, tracer = resolution.refine(
        scene,
        recipe,
        opts.threads,
        opts.resolution_mode,
        opts.voxel_budget,
        trace,
        skip=additive,
        keys=keys,
        earlier=earlier,
    )
    for r in done:
        log.info(r.summary())
    return done, tracer


def _decide(st, in_path, dest: Destination, opts: BakeOptions, scene: Scene, recipe: Recipe):
    """Incremental: volumes whose inputs hash is unchanged keep their earlier results.  Returns
    (hashes, reasons, kept_from) and clears `bake` on the volumes kept."""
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
    return hashes, reasons, kept_from


def _adaptive_args(opts: BakeOptions, recipe: Recipe) -> Stopping:
    """The stopping rule's arguments for the engines: target error, deadline, samples cap."""
    deadline = None if opts.time_budget is None else _time.perf_counter() + opts.time_budget
    samples = recipe.samples_used
    cap = DEFAULT_MAX_SAMPLES if opts.samples is None else 64 * samples
    max_samples = opts.max_samples or (cap if recipe.adaptive else None)
    return Stopping(target_error=recipe.target_error, deadline=deadline, max_samples=max_samples)


def _volumes(st, scene: Scene, traced: dict, kept_from: dict, target_error: float | None) -> list[BakedVolume]:
    """Every volume's values in stage order: traced now, or kept (those without earlier results
    are left out with a warning); warnings name the volumes that missed the target error and
    those traced black (results.black_volume)."""
    volumes: list[BakedVolume] = []
    missed: list[str] = []
    brightest = _brightest(st, scene)
    lit = bool(scene.lights) or bool(np.any(scene.emission > 0))
    for vol in scene.volumes:
        if not vol.bake:
            kept = kept_volume(kept_from.get(vol.path, st).GetPrimAtPath(vol.path), vol)
            if kept is None:
                warn(scene.warnings, f"{vol.path}: lightVolume:bake is false but it has no earlier results; left out")
            else:
                volumes.append(kept)
            continue
        baked, miss = traced_volume(vol, traced[vol.path], target_error, brightest)
        black = black_volume(baked, lit)
        if black:
            warn(scene.warnings, black)
        if miss:
            missed.append(f"{vol.path} ({miss})")
        volumes.append(baked)
    if missed:
        warn(
            scene.warnings,
            f"target error {target_error:g} not reached in {', '.join(missed)}; raise "
            "max_samples (--max-samples) or time_budget (--time-budget)",
        )
    return volumes


def _brightest(st: Usd.Stage, scene: Scene) -> str:
    """The light of largest emitted radiance, with the attributes that set it, for messages."""
    if not scene.lights:
        return ""
    light = max(scene.lights, key=lambda li: float(np.max(li.radiance)))
    prim = st.GetPrimAtPath(light.path)
    if not prim.IsValid() or not prim.GetAttribute("inputs:intensity"):
        return f"{light.path} (radiance {float(np.max(light.radiance)):.3g} nits)"
    parts = [f"{n.split(':')[-1]} {prim.GetAttribute(n).Get():g}" for n in ("inputs:intensity", "inputs:exposure")]
    return f"{light.path} ({', '.join(parts)})"


def _settings(st: Usd.Stage, vol, timecode) -> dict:
    """A volume's run-time and pack-time inputs; a generated child (not on the stage yet) has
    its parent's, with its own smoothBlending."""
    if vol.parent is None:
        return volume_settings(st.GetPrimAtPath(vol.path), timecode)
    return dict(
        volume_settings(st.GetPrimAtPath(vol.parent), timecode), **{schema.SMOOTH_BLENDING: vol.smooth_blending}
    )


def _outputs(
    st, dest: Destination, opts: BakeOptions, asm: Assembly, volumes: list[BakedVolume], packed, timecode, report
) -> commit.Outputs:
    """The shadow masks and the packed atlas of the volumes, and their file names (checked
    against the files the input uses)."""
    masks = shadowmask.bake_masks(
        st,
        [b.vol for b in volumes],
        packed,
        lambda: asm.tracer,
        asm.scene.origin,
        samples=opts.shadow_samples,
        seed=opts.seed,
        threads=opts.threads,
        time=timecode,
        progress=lambda status: report(0.999, status),
    )
    report(0.999, "writing files")
    settings = [_settings(st, b.vol, timecode) for b in volumes]
    atlas = pack.build(
        [
            (b.vol.path, b.vol.resolution, b.L0, b.L1, s, pack.dering_token(s, opts.dering))
            for b, s in zip(volumes, settings)
        ]
    )
    atlas, mask_uvw = shadowatlas.add_islands(
        atlas,
        [
            (m.resolution, shadowatlas.blur(m.values, m.resolution) if opts.shadow_blur else m.values)
            for m in masks.values()
        ],
    )
    asm.scene.warnings.extend(f"{p}: values beyond the half-float range clamped in the atlas" for p in atlas.clamped)
    names = vdb_names([b.vol.path for b in volumes])
    dest.check_no_clash(st, asm.scene.volumes, names)
    return commit.Outputs(volumes, atlas, names, packed, masks, dict(zip(masks, mask_uvw)))


def _commit(st, in_path, dest: Destination, opts: BakeOptions, out: commit.Outputs, report) -> list[VolumeStats]:
    """commit.commit, and on any failure the stage in memory as it was (in place: reloaded from
    its untouched file; live: its edit target's content restored)."""
    target = st.GetEditTarget().GetLayer() if dest.mode == "live" else None
    snapshot = None
    if target is not None:
        snapshot = Sdf.Layer.CreateAnonymous(".usda")
        snapshot.TransferContent(target)
    try:
        return commit.commit(st, in_path, dest, opts, out, report)
    except BaseException:
        if dest.mode == "in-place":
            st.GetRootLayer().Reload(force=True)  # drop what was authored in memory
        if target is not None and snapshot is not None:
            target.TransferContent(snapshot)  # the live stage's layer as it was
        raise
