"""What a stage holds for the baker, and what a bake will cost: `stage_info`, `format_info`.

Per volume: the resolution a bake would use (or the baked one), voxels, memory in the .vdb
(file size when baked, else an estimate) and in the atlas (its islands: (Rx+2)(Ry+2)(Rz+2)
texels x 3 RGBA textures x 2 bytes per half channel), and the bake's authored statistics.
Per light: path, type and emitted radiance.  The bake-time estimate is
voxels x samples x rays per sample / rays per second, with both rates measured by baking a
random subset of voxels at a few samples (`measure=True`), else taken from the stage's
earlier bake statistics or assumed (ASSUMED_RAYS_PER_SAMPLE, ASSUMED_RAYS_PER_SECOND_PER_CORE).
"""

from __future__ import annotations

import os
import time as _time
from collections.abc import Sequence
from typing import Any

import numpy as np
import OpenImageIO as oiio
from pxr import Usd

from usdlightvol.lights.distant import DistantLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.light import Light
from usdlightvol.lights.point import PointLight
from usdlightvol.numeric import refinement
from usdlightvol.options import DEFAULT_SAMPLES
from usdlightvol.scene.scene import Scene, read_scene
from usdlightvol.transport import radiance_cache
from usdlightvol.transport.integrator import PATHS_PER_CHUNK, PREPASS_FIRST, PREPASS_RAYS, ProbeIntegrator
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd import schema
from usdlightvol.usd.stage import open_stage

ASSUMED_RAYS_PER_SAMPLE = 5.0  # typical of closed rooms with one light
ASSUMED_RAYS_PER_SECOND_PER_CORE = 0.6e6  # Embree through embreex, batched, measured on x86-64
VDB_BYTES_PER_VOXEL = 52  # 4 Vec3f grids + 1 float grid, float32, before compression
ATLAS_BYTES_PER_TEXEL = 3 * 4 * 2  # 3 textures x RGBA x half
MEASURE_SAMPLES = 32


def _get(prim: Usd.Prim, name: str) -> Any:
    attr = prim.GetAttribute(name)
    return attr.Get() if attr and attr.HasAuthoredValue() else None


def _file_size(path: str | None) -> int | None:
    try:
        return os.path.getsize(path) if path else None
    except OSError:
        return None


def _atlas_header(path: str) -> list[int] | None:
    inp = oiio.ImageInput.open(path)
    if inp is None:
        return None
    try:
        size = inp.spec().getattribute("usdlightvol:atlasSize")
        return [int(v) for v in size] if size is not None else None
    finally:
        inp.close()


def _light_entry(light: Light) -> dict[str, Any]:
    if isinstance(light, DomeLight):
        value, quantity = light.mean_radiance(), "radiance (nits, mean over the sphere)"
    elif isinstance(light, PointLight):
        value, quantity = light.radiance, "radiant intensity (nits x area)"
    elif isinstance(light, DistantLight) and light.angle <= 0:
        value, quantity = light.radiance, "irradiance normal to the light"
    else:
        value, quantity = light.radiance, "radiance (nits)"
    return {
        "path": light.path,
        "type": type(light).__name__,
        "quantity": quantity,
        "radiance": [float(v) for v in value],
    }


def _measure(scene: Scene, tracer: Tracer, threads: int | None, seed: int = 0) -> tuple[float, float, int, float]:
    """Bake a random subset of voxels at MEASURE_SAMPLES: (rays per sample, rays/s, voxels,
    validity pre-pass rays per voxel: PREPASS_FIRST in open space, up to PREPASS_RAYS near
    geometry)."""
    threads = threads or os.cpu_count() or 1
    vols = [v for v in scene.volumes if v.bake] or scene.volumes
    total = sum(v.voxel_count for v in vols)
    want = min(total, (PATHS_PER_CHUNK // MEASURE_SAMPLES) * threads)
    integ = ProbeIntegrator(scene, tracer, MEASURE_SAMPLES, seed, threads)
    rng = np.random.default_rng(seed)
    picks = []
    for vol in vols:
        k = max(1, int(round(want * vol.voxel_count / total)))
        centres = vol.centres_world() - scene.origin
        picks.append(centres[rng.choice(len(centres), size=min(k, len(centres)), replace=False)])
    # paths as a bake takes them, with the radiance cache (its own build not timed)
    integ = integ.with_cache(
        radiance_cache.RadianceCache.build(integ, picks, radiance_cache.initial_cell_size(scene), seed, threads)
    )
    rays, secs, done, pre = 0, 0.0, 0, 0
    for vi, (vol, pts) in enumerate(zip(vols, picks)):
        r0 = tracer.rays
        integ.backface_fraction(pts, vol.voxel_edge)  # the pre-pass alone, as run() takes it
        r1, t0 = tracer.rays, _time.perf_counter()
        integ.run(pts, vol.path, vi, spacing=vol.voxel_edge)
        secs += _time.perf_counter() - t0
        pre, rays, done = pre + r1 - r0, rays + tracer.rays - r1, done + len(pts)
    per_sample = max(rays - pre, 0) / (done * MEASURE_SAMPLES)  # the pre-pass is per voxel
    return per_sample, rays / max(secs, 1e-9), done, pre / max(done, 1)


def stage_info(
    stage_or_path: Usd.Stage | str | os.PathLike[str],
    samples: int | None = None,
    measure: bool = True,
    threads: int | None = None,
    time: Usd.TimeCode = Usd.TimeCode.Default(),
) -> dict[str, Any]:
    """A JSON-serialisable description of a stage's light volumes, lights and geometry, with an
    estimated bake time at `samples` per voxel (None: the samples of the earlier bake, else the
    baker's default).
    measure: time a small bake of a random voxel subset (a second or so) for the rates."""
    st = stage_or_path if isinstance(stage_or_path, Usd.Stage) else open_stage(os.fspath(stage_or_path))
    scene = read_scene(st, time)
    volumes: list[dict[str, Any]] = []  # JSON objects, as the other entries
    atlas_files: set[str] = set()
    prior_rays = prior_work = 0
    for vol in scene.volumes:
        prim = st.GetPrimAtPath(vol.path)
        baked_res = _get(prim, schema.BAKED_RESOLUTION)
        vdb_asset = _get(prim, schema.VDB_FILE)
        atlas_asset = _get(prim, schema.ATLAS_FILE)
        baked = baked_res is not None and vdb_asset is not None
        res = tuple(int(r) for r in baked_res) if baked else tuple(vol.resolution)
        voxels = int(np.prod(res))
        vdb_path = vdb_asset.resolvedPath if vdb_asset else None
        vdb_bytes = _file_size(vdb_path)
        stats: dict[str, Any] = {}
        for key, name in (
            ("samples", schema.STAT_SAMPLES),
            ("rays", schema.STAT_RAYS),
            ("seconds", schema.STAT_SECONDS),
            ("invalidVoxels", schema.STAT_INVALID),
            ("meanL0", schema.STAT_MEAN_L0),
        ):
            v = _get(prim, name)
            if v is not None:
                stats[key] = [float(x) for x in v] if key == "meanL0" else (float(v) if key == "seconds" else int(v))
        if stats.get("samples") and stats.get("rays"):
            prior_rays += max(stats["rays"] - voxels * PREPASS_FIRST, 0)  # its pre-pass took at least these
            prior_work += (voxels - stats.get("invalidVoxels", 0)) * stats["samples"]
        if atlas_asset and atlas_asset.resolvedPath:
            atlas_files.add(atlas_asset.resolvedPath)
        volumes.append(
            {
                "path": vol.path,
                "resolution": list(res),
                "resolution_to_bake": list(vol.resolution),
                "voxels": voxels,
                "voxel_size": [float(x) for x in vol.axis_lengths() / np.array(vol.resolution)],
                "bake": bool(vol.bake),
                "baked": bool(baked),
                "vdb_file": vdb_path or (vdb_asset.path if vdb_asset else None),
                "vdb_bytes": vdb_bytes if vdb_bytes is not None else voxels * VDB_BYTES_PER_VOXEL,
                "vdb_bytes_estimated": vdb_bytes is None,
                "atlas_bytes": int(np.prod(np.array(res) + 2)) * ATLAS_BYTES_PER_TEXEL,
                "stats": stats,
                "resolution_mode": vol.mode,
                **(
                    {
                        "voxel_budget": vol.budget_voxels(),
                        "children": sum(1 for c in prim.GetChildren() if schema.is_generated(c)),
                    }
                    if vol.mode == "lighting"
                    else {}
                ),
            }
        )
    atlases: list[dict[str, Any]] = []
    for path in sorted(atlas_files):
        size = _atlas_header(path)
        atlases.append(
            {
                "file": path,
                "bytes": _file_size(path),
                "size": size,
                "gpu_bytes": int(np.prod(size)) * 4 * 2 if size else None,
            }
        )

    # a volume laid out by the lighting bakes its budget at most, after a pilot at its own grid
    to_bake = sum(v.budget_voxels() if v.laid_out() else v.voxel_count for v in scene.volumes if v.bake)
    pilot = sum(v.voxel_count for v in scene.volumes if v.laid_out())
    prior_samples = [v["stats"]["samples"] for v in volumes if v["stats"].get("samples")]
    samples_used = samples or (prior_samples[0] if prior_samples else DEFAULT_SAMPLES)
    tracer = None
    if measure and scene.volumes:
        t0 = _time.perf_counter()
        tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
        tracer.closest(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))  # Embree builds its BVH lazily
        build = _time.perf_counter() - t0
        rps, rate, n, prepass = _measure(scene, tracer, threads)
        method = (
            f"measured: {n} random voxels baked at {MEASURE_SAMPLES} samples on {threads or os.cpu_count()} "
            f"threads; scene set-up {build:.2f} s not included"
        )
    elif prior_work:
        rps, prepass = prior_rays / prior_work, float(PREPASS_FIRST)
        rate = ASSUMED_RAYS_PER_SECOND_PER_CORE * (threads or os.cpu_count() or 1)
        method = "rays per sample from the earlier bake's stats; rays/s assumed (0.6 M per core)"
    else:
        rps, prepass = ASSUMED_RAYS_PER_SAMPLE, float(PREPASS_RAYS)  # the pre-pass at its most
        rate = ASSUMED_RAYS_PER_SECOND_PER_CORE * (threads or os.cpu_count() or 1)
        method = "assumed: 5 rays per sample, 0.6 M rays/s per core"
    rays = to_bake * (samples_used * rps + prepass) + pilot * (refinement.PILOT_SAMPLES * rps + prepass)
    return {
        "stage": st.GetRootLayer().identifier,
        "meters_per_unit": float(scene.meters_per_unit),
        "up_axis": scene.up_axis,
        "volumes": volumes,
        "atlases": atlases,
        "lights": [_light_entry(light) for light in scene.lights],
        "meshes": len(scene.prim_paths),
        "triangles": int(len(scene.triangles)),
        "emissive_triangles": int(np.any(scene.emission > 0, axis=1).sum()) if len(scene.emission) else 0,
        "estimate": {
            "voxels": int(to_bake),
            "pilot_voxels": int(pilot),
            "samples": int(samples_used),
            "rays_per_sample": float(rps),
            "prepass_rays_per_voxel": float(prepass),
            "rays_per_second": float(rate),
            "rays": float(rays),
            "seconds": float(rays / rate) if rate > 0 else None,
            "method": method,
        },
        "warnings": list(scene.warnings),
        "approximations": list(scene.approximations),
    }


def _bytes(n: float | None) -> str:
    if n is None:
        return "-"
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return str(n)


def text_table(rows: Sequence[tuple[object, ...]]) -> list[str]:
    """Left-aligned columns, a rule under the header row (rows[0])."""
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return lines


def format_info(info: dict[str, Any]) -> str:
    """The stage_info dict as readable tables."""
    out = [f"stage   {info['stage']}   (metersPerUnit {info['meters_per_unit']:g}, up {info['up_axis']})", ""]
    rows: list[tuple[object, ...]] = [
        ("volume", "resolution", "voxels", "baked", "vdb", "atlas", "samples", "rays", "seconds", "invalid")
    ]
    for v in info["volumes"]:
        s = v["stats"]
        vdb = _bytes(v["vdb_bytes"]) + (" (est.)" if v["vdb_bytes_estimated"] else "")
        baked = "yes" if v["baked"] else "no"
        if not v["bake"]:
            baked += " (kept)"
        rows.append(
            (
                v["path"],
                "x".join(map(str, v["resolution"])),
                v["voxels"],
                baked,
                vdb,
                _bytes(v["atlas_bytes"]),
                s.get("samples", "-"),
                f"{s['rays']:.3g}" if "rays" in s else "-",
                f"{s['seconds']:.2f}" if "seconds" in s else "-",
                s.get("invalidVoxels", "-"),
            )
        )
    out += text_table(rows) if info["volumes"] else ["no light volumes (apply LightVolumeAPI to an Xformable prim)"]
    for v in info["volumes"]:
        if v["resolution_mode"] == "lighting":
            out.append(
                f"lighting  {v['path']}: a pilot at {'x'.join(map(str, v['resolution_to_bake']))}, then at most "
                f"{v['voxel_budget']} voxels as a coarse grid and generated children ({v['children']} authored now)"
            )
    for a in info["atlases"]:
        size = "x".join(map(str, a["size"])) if a["size"] else "?"
        out.append(f"atlas   {a['file']}   {size} texels, file {_bytes(a['bytes'])}, GPU {_bytes(a['gpu_bytes'])}")
    out.append("")
    if info["lights"]:
        rows = [("light", "type", "radiance (rgb)", "quantity")]
        for light in info["lights"]:
            rgb = " ".join(f"{c:.4g}" for c in light["radiance"])
            rows.append((light["path"], light["type"], rgb, light["quantity"]))
        out += text_table(rows)
    else:
        out.append("no UsdLux lights")
    out.append("")
    out.append(
        f"geometry  {info['meshes']} meshes, {info['triangles']} triangles ({info['emissive_triangles']} emissive)"
    )
    e = info["estimate"]
    secs = e["seconds"]
    when = "-" if secs is None else (f"{secs:.1f} s" if secs < 120 else f"{secs / 60:.1f} min")
    out.append(
        f"estimate  {e['voxels']} voxels x {e['samples']} samples x {e['rays_per_sample']:.2f} rays/sample "
        f"/ {e['rays_per_second'] / 1e6:.2f} M rays/s = {when}"
    )
    out.append(f"          ({e['method']})")
    if e.get("pilot_voxels"):
        out.append(
            f"          (with the pilots of the lighting layouts: {e['pilot_voxels']} voxels at {refinement.PILOT_SAMPLES} samples)"
        )
    for a in info.get("approximations", []):
        out.append(f"approx.   {a}")
    for w in info["warnings"]:
        out.append(f"warning   {w}")
    return "\n".join(out)
