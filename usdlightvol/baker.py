"""The bake: stage -> scene -> trace -> integrate -> store (VDB + atlas) -> write back.

    bake("in.usda")                    author into in.usda's root layer (atomically)
    bake("in.usda", output="out.usda") new layer sublayering in.usda, holding only the bake
    bake(stage)                        a live Usd.Stage (DCC hook): author into its edit
                                       target in memory; data files beside its root layer
"""
from __future__ import annotations

import hashlib
import logging
import os
import threading
import time as _time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pxr import Sdf, Usd, UsdGeom

from . import atlas as atlas_io
from . import guides, pointlights, schema, sh, vdb, validity
from .errors import BakeError
from .integrate import ProbeIntegrator
from .scene import read_scene
from .stageio import open_stage
from .trace import Tracer
from .volumes import slug
from .writeback import AtomicFiles, author_volume, relative_asset, volume_values

log = logging.getLogger("usdlightvol")

DEFAULT_SAMPLES = 2048


@dataclass
class BakeOptions:
    samples: int = DEFAULT_SAMPLES     # direction samples per voxel
    seed: int = 0
    threads: int | None = None          # default: all cores
    time: float | None = None           # time code (default: Usd.TimeCode.Default())
    max_depth: int | None = None        # None: unbounded (Russian roulette)
    target_error: float | None = None   # adaptive: sample each voxel until its error is below this
    time_budget: float | None = None    # wall seconds for tracing (best result so far at the end)
    max_samples: int | None = None      # adaptive cap per voxel (default 64 x samples)
    qmc: bool = True                    # scrambled Sobol directions (False: independent random)
    probes: bool = True                 # author the guide Points child showing the probes
    dering: bool = False                # dering L1 in the atlas (the VDB keeps the raw values)
    progress: Callable[[int, int], None] | None = None   # (voxel passes done, expected total)


@dataclass
class VolumeStats:
    path: str
    resolution: tuple[int, int, int]
    voxels: int
    rays: int
    seconds: float
    invalid: int
    mean_L0: list[float]
    baked: bool
    vdb_file: str = ""
    samples: float = 0.0                # mean direction samples per voxel
    error_L0: float = 0.0               # estimated relative RMS errors (see ProbeResult)
    error_L1: float = 0.0


@dataclass
class BakeResult:
    layer: str
    atlas_file: str
    volumes: list[VolumeStats]
    rays: int
    seconds: float
    trace_seconds: float
    lights: int
    triangles: int
    warnings: list[str] = field(default_factory=list)
    point_lights: list[str] = field(default_factory=list)   # lights packed for run time

    @property
    def voxels(self) -> int:
        return sum(v.voxels for v in self.volumes if v.baked)

    @property
    def rays_per_second(self) -> float:
        return self.rays / self.trace_seconds if self.trace_seconds > 0 else 0.0


def _asset(st: Usd.Stage, prim_path: str, name: str):
    """The resolved asset authored at prim_path.name, or None."""
    attr = st.GetPrimAtPath(prim_path).GetAttribute(name)
    value = attr.Get() if attr else None
    return value if value is not None and value.resolvedPath else None


def _vdb_names(paths: list[str]) -> dict[str, str]:
    """A file-name part per volume prim path; paths whose slugs collide get a short hash."""
    slugs = [slug(p) for p in paths]
    return {p: s if slugs.count(s) == 1 else f"{s}-{hashlib.sha1(p.encode()).hexdigest()[:6]}"
            for p, s in zip(paths, slugs)}


def _existing(prim: Usd.Prim, volume) -> tuple[np.ndarray, np.ndarray] | None:
    """Results of an earlier bake of a volume with lightVolume:bake = false."""
    attr = prim.GetAttribute(schema.VDB_FILE)
    asset = attr.Get() if attr else None
    if not asset or not asset.resolvedPath:
        return None
    try:
        data = vdb.read(asset.resolvedPath)
    except (RuntimeError, KeyError, OSError, ValueError) as e:
        raise BakeError(f"{prim.GetPath()}: cannot read its earlier results {asset.resolvedPath}: {e}") from None
    return data["L0"].astype(np.float64), data["L1"].astype(np.float64), tuple(data["resolution"])


def bake(stage: Usd.Stage | str | os.PathLike, output: str | os.PathLike | None = None,
         options: BakeOptions | None = None, **kwargs) -> BakeResult:
    """Bake every LightVolumeAPI prim of a stage; see the module doc for the three modes."""
    opts = options or BakeOptions(**kwargs)
    t_start = _time.perf_counter()
    live = isinstance(stage, Usd.Stage)
    if live:
        in_path = stage.GetRootLayer().realPath
        st = stage
    else:
        in_path = str(stage)
        st = open_stage(in_path)
    if opts.samples < 1:
        raise BakeError(f"samples must be >= 1, got {opts.samples}")
    if opts.target_error is not None and not opts.target_error > 0:
        raise BakeError(f"target error must be > 0, got {opts.target_error}")
    if opts.time_budget is not None and not opts.time_budget > 0:
        raise BakeError(f"time budget must be > 0 seconds, got {opts.time_budget}")
    timecode = Usd.TimeCode.Default() if opts.time is None else Usd.TimeCode(opts.time)
    scene = read_scene(st, timecode)
    packed = pointlights.pack_stage(st, timecode)         # runtime lights: never baked
    if not scene.volumes:
        raise BakeError(f"{in_path or st.GetRootLayer().identifier}: no prim has LightVolumeAPI; nothing to bake")
    if not scene.lights and not np.any(scene.emission > 0) and not packed:
        msg = f"{in_path}: no lights and no emissive geometry: all volumes bake to zero"
        scene.warnings.append(msg)
        log.warning(msg)

    # Where the results go.
    if output is not None:
        out_layer_path = Path(output).resolve()
        used = {Path(l.realPath).resolve() for l in st.GetUsedLayers() if l.realPath}
        if out_layer_path in used:
            raise BakeError(f"{out_layer_path}: the output is a layer of the input stage; "
                            "omit -o to author into the input, or name a new file")
        if not in_path:
            raise BakeError("the stage has no file on disk to sublayer: save it first, or bake without output=")
    elif live:
        target = st.GetEditTarget().GetLayer()
        if not target.realPath:
            raise BakeError(f"{target.identifier}: the edit target is not a file on disk; set an edit target "
                            "layer that is, or pass output=")
        out_layer_path = Path(target.realPath).resolve()   # data files beside the layer authored
    elif in_path:
        out_layer_path = Path(in_path).resolve()
    else:
        raise BakeError("the stage has no file on disk: pass output= (a layer path) for the results")
    out_dir = out_layer_path.parent
    if not out_dir.is_dir():
        raise BakeError(f"{out_dir}: output folder does not exist")
    if not os.access(out_dir, os.W_OK):
        raise BakeError(f"{out_dir}: output folder is not writable")
    stem = out_layer_path.stem

    tracer = Tracer(scene.vertices, scene.triangles)
    integ = ProbeIntegrator(scene, tracer, opts.samples, opts.seed, opts.threads, opts.max_depth, opts.qmc)
    deadline = None if opts.time_budget is None else _time.perf_counter() + opts.time_budget
    adaptive = opts.target_error is not None or opts.time_budget is not None
    target = opts.target_error if opts.target_error is not None else (0.0 if adaptive else None)
    max_samples = opts.max_samples or (64 * integ.samples if adaptive else None)
    total = sum(v.voxel_count for v in scene.volumes if v.bake)
    done = [0]
    lock = threading.Lock()

    def tick(n):                          # called from worker threads
        with lock:
            done[0] += n
            if opts.progress:
                opts.progress(done[0], max(total, done[0]))

    stats: list[VolumeStats] = []
    baked: list[tuple] = []
    trace_seconds = 0.0
    for vi, vol in enumerate(scene.volumes):
        prim = st.GetPrimAtPath(vol.path)
        if not vol.bake:
            prev = _existing(prim, vol)
            if prev is None:
                msg = f"{vol.path}: lightVolume:bake is false but it has no earlier results; left out"
                scene.warnings.append(msg)
                log.warning(msg)
                continue
            L0, L1, res = prev
            vol.resolution = res
            baked.append((vol, L0, L1, np.ones(len(L0)), 0, 0.0, 0, False, None))
            continue
        rays0 = tracer.rays
        t0 = _time.perf_counter()
        pts = vol.centres_world() - scene.origin
        res = integ.run(pts, vol.path, vi, tick, target_error=target, deadline=deadline, max_samples=max_samples,
                        resolution=vol.resolution)
        dt = _time.perf_counter() - t0
        trace_seconds += dt
        valid = ~validity.invalid_mask(res.backface)
        L0 = res.L0
        L1 = res.L1
        if not valid.all():
            both = validity.fill_invalid(np.concatenate([L0, L1.reshape(-1, 9)], axis=1), valid, vol.resolution)
            L0, L1 = both[:, :3], both[:, 3:].reshape(-1, 3, 3)
        if not (np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))):
            raise BakeError(f"{vol.path}: the bake produced non-finite values (please report this scene)")
        baked.append((vol, L0, L1, valid.astype(np.float64), tracer.rays - rays0, dt, int((~valid).sum()), True, res))

    atlas = atlas_io.build([(v.path, v.resolution, L0, sh.dering(L0, L1) if opts.dering else L1)
                            for v, L0, L1, *_ in baked])
    scene.warnings.extend(f"{p}: values beyond the half-float range clamped in the atlas" for p in atlas.clamped)
    atlas_path = out_dir / f"{stem}.lightvolumes.exr"

    names = _vdb_names([v.path for v, *_ in baked])
    if output is not None:   # never overwrite data files that the input's own opinions point at
        inputs = {Path(a.resolvedPath).resolve() for v in scene.volumes
                  for a in (_asset(st, v.path, schema.VDB_FILE), _asset(st, v.path, schema.ATLAS_FILE)) if a}
        clash = inputs & ({atlas_path.resolve()} | {(out_dir / f"{stem}.{n}.vdb").resolve() for n in names.values()})
        if clash:
            raise BakeError(f"{sorted(clash)[0]}: the input stage uses this file; choose another output name")
    target = st.GetEditTarget().GetLayer() if live and output is None else None
    snapshot = None
    if target is not None:
        snapshot = Sdf.Layer.CreateAnonymous(".usda")
        snapshot.TransferContent(target)
    try:
        _store(st, scene, baked, atlas, atlas_path, out_dir, out_layer_path, in_path, stem, output, live, opts, stats,
               packed, names)
    except BaseException:
        if not live and output is None:
            st.GetRootLayer().Reload(force=True)      # drop what was authored in memory
        if snapshot is not None:
            target.TransferContent(snapshot)          # the live stage's layer as it was
        raise
    return BakeResult(str(out_layer_path), str(atlas_path), stats, tracer.rays, _time.perf_counter() - t_start,
                      trace_seconds, len(scene.lights), len(scene.triangles), scene.warnings,
                      [p.path for p in packed])


def _store(st, scene, baked, atlas, atlas_path, out_dir, out_layer_path, in_path, stem, output, live, opts, stats,
           packed, names):
    """Write the atlas, the VDBs and the layer through temporary files; rename at the end."""
    with AtomicFiles() as files:
        atlas_io.write(files.reserve(atlas_path), atlas)
        if live and output is None:
            layer = st.GetEditTarget().GetLayer()
        elif output is None:
            layer = st.GetRootLayer()
        else:
            layer = Sdf.Layer.CreateAnonymous(".usda")
            layer.subLayerPaths.append(relative_asset(in_path, out_dir))
            root = st.GetRootLayer()
            layer.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(st))
            layer.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(st))
            if root.defaultPrim:
                layer.defaultPrim = root.defaultPrim
        with Sdf.ChangeBlock():
            for (vol, L0, L1, valid, rays, secs, invalid, fresh, res), entry in zip(baked, atlas.entries):
                vdb_path = out_dir / f"{stem}.{names[vol.path]}.vdb"
                traced = res.samples[res.samples > 0] if res is not None else np.zeros(0)
                samples = float(traced.mean()) if len(traced) else 0.0    # over the voxels traced
                error = res.summary_error(valid > 0) if res is not None else (0.0, 0.0)
                if fresh:
                    vdb.write(files.reserve(vdb_path), vol, L0, L1, valid,
                              {"samples": int(round(samples)), "seed": opts.seed, "rays": str(rays),
                               "estimatedErrorL0": error[0], "estimatedErrorL1": error[1]},
                              res.se_L0, res.se_L1)
                    vdb_asset = relative_asset(vdb_path, out_dir)
                else:   # kept results: re-point at the existing file from the layer written
                    kept = st.GetPrimAtPath(vol.path).GetAttribute(schema.VDB_FILE).Get().resolvedPath
                    vdb_asset = relative_asset(kept, out_dir)
                values = volume_values(world=vol.world, resolution=vol.resolution,
                                       atlas_asset=relative_asset(atlas_path, out_dir), vdb_asset=vdb_asset,
                                       uvw=entry, samples=int(round(samples)), rays=rays, seconds=secs,
                                       invalid=invalid, mean_l0=L0.mean(axis=0), error=error)
                if not fresh:
                    values = {k: v for k, v in values.items() if k in (schema.UVW_MIN, schema.UVW_SCALE,
                                                                       schema.ATLAS_FILE, schema.VDB_FILE)}
                author_volume(layer, vol.path, values)
                if fresh:
                    guides.author_guides(layer, vol.path, vol.resolution, L0, valid, vdb_asset,
                                         probes=opts.probes, world=vol.world)
                else:
                    guides.author_guides_from_vdb(layer, vol.path, kept, vdb_asset, probes=opts.probes,
                                                  world=vol.world)
                stats.append(VolumeStats(vol.path, tuple(vol.resolution), vol.voxel_count, rays, secs, invalid,
                                         [float(x) for x in L0.mean(axis=0)], fresh,
                                         str(vdb_path) if fresh else vdb_asset, samples, error[0], error[1]))
            for light in packed:
                pointlights.author(layer, light, light.path)
            pointlights.clear_stale(layer, {light.path for light in packed})
        if not (live and output is None):
            tmp = files.reserve(out_layer_path)
            if not layer.Export(tmp):
                raise BakeError(f"{out_layer_path}: cannot write layer")
    if not live and output is None:
        st.GetRootLayer().Reload(force=True)           # in memory == on disk again
