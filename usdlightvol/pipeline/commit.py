"""Writing a bake: the atlas, the VDBs and the layer through temporary files, renamed at the
end (writeback.AtomicFiles): a failed or cancelled commit leaves every file as it was."""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom

from usdlightvol.errors import BakeError
from usdlightvol.options import BakeOptions, record_text
from usdlightvol.pipeline import rebake
from usdlightvol.pipeline.destination import Destination
from usdlightvol.pipeline.results import BakedVolume, VolumeStats
from usdlightvol.runtime import pointlights
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import shadowatlas, vdb
from usdlightvol.usd import generated, schema
from usdlightvol.usd.writeback import AtomicFiles, author_volume, export_layer, relative_asset, volume_values
from usdlightvol.views import guides

# the attributes a kept volume's prim is re-authored with (its atlas island moved; the rest stays)
_KEPT = (schema.UVW_MIN, schema.UVW_SCALE, schema.ATLAS_FILE, schema.VDB_FILE, schema.ATLAS_DERING)


@dataclass
class Outputs:
    """Everything a bake writes, computed before the commit."""

    volumes: list[BakedVolume]
    atlas: atlas_io.Atlas
    names: dict[str, str]  # volume path -> the file-name part of its VDB (destination.vdb_names)
    packed: list[pointlights.PackedLight]  # runtime point lights, authored on their prims
    masks: dict = field(default_factory=dict)  # volume path -> shadowmask.VolumeMask
    mask_uvw: dict = field(default_factory=dict)  # volume path -> its mask island's (uvwMin, uvwScale)
    hashes: dict = field(default_factory=dict)  # volume path -> rebake.InputsHash
    kept_from: dict = field(default_factory=dict)  # volume path -> the stage its kept results come from
    numbers: dict = field(default_factory=dict)  # the options that changed the numbers (Recipe.numbers)


VDB_THREADS = 2  # threads writing VDB files (10,000 small volumes: 5.9 -> 5.4 ms each; docs/hard_cases.md)


def _whole(final: Path, read_back: Callable[..., bool], *args: object) -> None:
    """BakeError unless the file just written for `final` reads back whole: a short write (a
    full disk, a file-size limit) that the writing library did not report fails the bake here,
    before any rename, so the earlier files stay."""
    try:
        ok = read_back(*args)
    except (BakeError, RuntimeError, OSError, ValueError, KeyError, Tf.ErrorException):
        ok = False
    if not ok:
        raise BakeError(
            f"{final}: the file written does not read back whole (a full disk or a file-size limit?); "
            "nothing was replaced"
        )


def _same_atlas(path: str, image: np.ndarray) -> bool:
    return bool(np.array_equal(atlas_io.read(path), image))


def _layer_opens(path: str) -> bool:
    return Sdf.Layer.OpenAsAnonymous(path) is not None


def _write_vdb(final: Path, tmp: str, vol, L0, L1, valid, metadata: dict, se_L0, se_L1, shadow) -> None:
    _whole(final, vdb.reads_back, tmp, vdb.write(tmp, vol, L0, L1, valid, metadata, se_L0, se_L1, shadow=shadow))


def _write_vdbs(jobs: list[tuple], threads: int) -> None:
    """Write and read back the VDB files (_write_vdb's arguments each), on up to VDB_THREADS
    threads while this one waits: pyopenvdb lets go of the GIL while it writes, so the writes
    overlap (a bake of many small volumes spends half its write phase in OpenVDB); nothing
    else runs meanwhile, so no thread waits on another for the GIL.  The first failure, in
    job order, is raised; an error or Ctrl-C drops the jobs not started and waits for those
    running, so no file is written afterwards."""
    pool = ThreadPoolExecutor(max(1, min(threads, VDB_THREADS)), thread_name_prefix="usdlightvol-vdb")
    try:
        for job in [pool.submit(_write_vdb, *args) for args in jobs]:
            job.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def commit(
    st: Usd.Stage,
    in_path: str,
    dest: Destination,
    opts: BakeOptions,
    out: Outputs,
    report: Callable[[float, str], None],
) -> list[VolumeStats]:
    """Write the atlas, the VDBs and the layer through temporary files; rename at the end.
    Returns each volume's statistics, in the order of out.volumes."""
    stats: list[VolumeStats] = []
    with AtomicFiles() as files:
        atlas_tmp = files.reserve(dest.atlas_path)
        atlas_io.write(atlas_tmp, out.atlas)
        _whole(dest.atlas_path, _same_atlas, atlas_tmp, out.atlas.image)
        if dest.mode == "live":
            layer = st.GetEditTarget().GetLayer()
        elif dest.mode == "in-place":
            layer = st.GetRootLayer()
        elif dest.mode == "flatten":
            layer = st.Flatten()
        else:
            layer = Sdf.Layer.CreateAnonymous(".usda")
            assert dest.anchor is not None  # a sublayer bake writes a file: its folder anchors the assets
            layer.subLayerPaths.append(relative_asset(in_path, dest.anchor))
            root = st.GetRootLayer()
            layer.pseudoRoot.SetInfo("upAxis", UsdGeom.GetStageUpAxis(st))
            layer.pseudoRoot.SetInfo("metersPerUnit", UsdGeom.GetStageMetersPerUnit(st))
            if root.defaultPrim:
                layer.defaultPrim = root.defaultPrim
        atlas_asset = dest.asset(dest.atlas_path)
        writes: list[tuple] = []  # the VDB files, written after the layer's opinions (_write_vdbs)
        with Sdf.ChangeBlock():
            worlds = {b.vol.path: b.vol.world for b in out.volumes}
            for b in out.volumes:  # a volume traced now drops the generated children it no longer has
                if b.fresh and b.vol.parent is None:
                    keep = {c.vol.path for c in out.volumes if c.vol.parent == b.vol.path}
                    generated.clear_stale(layer, b.vol.path, keep)
            for b, entry, dering in zip(out.volumes, out.atlas.entries, out.atlas.dering):
                vol, L0, L1, valid, rays, secs, invalid, fresh, res = (
                    b.vol,
                    b.L0,
                    b.L1,
                    b.valid,
                    b.rays,
                    b.seconds,
                    b.invalid,
                    b.fresh,
                    b.res,
                )
                vdb_path = dest.vdb_path(out.names[vol.path])
                samples, error = b.samples, b.error
                if fresh:
                    assert res is not None  # traced now: the integrator's result is there
                    vdb_tmp = files.reserve(vdb_path)
                    writes.append(
                        (
                            vdb_path,
                            vdb_tmp,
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
                            out.masks.get(vol.path),
                        )
                    )
                    vdb_asset = dest.asset(vdb_path)
                else:  # kept results: re-point at the existing file from the layer written
                    src = out.kept_from.get(vol.path, st)
                    kept = src.GetPrimAtPath(vol.path).GetAttribute(schema.VDB_FILE).Get().resolvedPath
                    vdb_asset = dest.asset(Path(kept))
                values = volume_values(
                    world=vol.world,
                    resolution=vol.resolution,
                    atlas_asset=atlas_asset,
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
                    values[schema.STAT_OPTIONS] = (Sdf.ValueTypeNames.String, record_text(out.numbers))
                if vol.path in out.hashes:
                    values[rebake.INPUTS_HASH] = (Sdf.ValueTypeNames.String, out.hashes[vol.path].text())
                if fresh and vol.layout_record is not None:  # resolution.LAYOUT_RECORD
                    values["lightVolume:stats:layout"] = (Sdf.ValueTypeNames.String, vol.layout_record)
                if not fresh:
                    values = {k: v for k, v in values.items() if k in _KEPT}
                if not fresh and src is not st:  # kept from the earlier output layer: carry its opinions over
                    Sdf.CreatePrimInLayer(layer, Sdf.Path(vol.path))
                    Sdf.CopySpec(src.GetRootLayer(), Sdf.Path(vol.path), layer, Sdf.Path(vol.path))
                if vol.path in out.mask_uvw:
                    values.update(
                        shadowatlas.volume_values(
                            out.masks[vol.path].resolution, out.mask_uvw[vol.path], blur=opts.shadow_blur
                        )
                    )
                else:
                    shadowatlas.clear(layer, vol.path)
                if vol.parent is not None and fresh:
                    generated.define(layer, vol, worlds[vol.parent])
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
                        vol.resolution,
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
            for light in out.packed:
                pointlights.author(layer, light, light.path)
            pointlights.clear_stale(layer, {light.path for light in out.packed})
        _write_vdbs(writes, opts.threads or os.cpu_count() or 1)
        report(0.999, "writing files")  # the last point where a cancel is honoured
        if dest.layer is not None:
            tmp = files.reserve(dest.layer)
            export_layer(layer, tmp, dest.layer)
            _whole(dest.layer, _layer_opens, tmp)
    if dest.mode == "in-place":
        st.GetRootLayer().Reload(force=True)  # in memory == on disk again
    return stats
