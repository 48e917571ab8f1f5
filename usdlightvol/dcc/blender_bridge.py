"""The project side of the Blender add-on (usdlightvol/dcc/blender/): bake a stage Blender exported.

Blender's Python has neither this package's dependencies (Debian's OpenVDB, embreex) nor a
numpy they accept, so the add-on runs this module with the project's Python:

    python -m usdlightvol.dcc.blender_bridge exported.usdc --out DIR [--samples N] [--seed S]

It reads the stage `bpy.ops.wm.usd_export(export_custom_properties=True)` wrote, where an Empty
marked as a light volume carries the custom properties `light_volume` (true) and, optionally,
`light_volume_resolution` (three ints; default voxels per metre) as `userProperties:*`
attributes.  It writes DIR/marked.usda (the export with LightVolumeAPI applied to those prims:
a layer that sublayers the export), bakes it into DIR/lit.usda (data files beside it), and
prints JSON lines on stdout: {"progress": f, "status": s} while baking, then one
{"result": {...}} with, per volume, its prim path, Blender object name, VDB file, resolution,
world matrix, estimated error, mean L0 and the world positions of its valid probes; or {"error": message}.  Exit codes as
the CLI's (0 done, 1 bad input, 130 cancelled by SIGINT or SIGTERM, which it always honours).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from pxr import Gf, Sdf, Usd

MARK = "userProperties:light_volume"
RESOLUTION = "userProperties:light_volume_resolution"
OBJECT_NAME = "userProperties:blender:object_name"


def mark(exported: Path, out: Path) -> tuple[Path, dict[str, str]]:
    """out/marked.usda: a layer over `exported` applying LightVolumeAPI (and the resolution)
    to every prim whose MARK is true; and prim path -> Blender object name."""
    from usdlightvol.usd import schema

    schema.register()

    stage = Usd.Stage.Open(str(exported))
    layer = Sdf.Layer.CreateNew(str(out / "marked.usda"))
    layer.subLayerPaths.append(str(exported.resolve()))
    root = stage.GetRootLayer()  # the root layer decides the stage's units and axis: the export's
    for key in ("metersPerUnit", "upAxis"):
        if root.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, root.pseudoRoot.GetInfo(key))
    if root.defaultPrim:
        layer.defaultPrim = root.defaultPrim
    names: dict[str, str] = {}
    edit = Usd.Stage.Open(layer)
    for prim in stage.Traverse():
        attr = prim.GetAttribute(MARK)
        if not (attr and attr.Get()):
            continue
        target = edit.GetPrimAtPath(prim.GetPath())
        target.AddAppliedSchema(schema.LIGHT_VOLUME_API)
        res = prim.GetAttribute(RESOLUTION)
        if res and res.Get() is not None:
            target.CreateAttribute(schema.ADAPTIVE, Sdf.ValueTypeNames.Bool).Set(False)
            target.CreateAttribute(schema.RESOLUTION, Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(*res.Get()))
        name = prim.GetAttribute(OBJECT_NAME)
        names[str(prim.GetPath())] = str(name.Get()) if name and name.Get() else prim.GetName()
    layer.Save()
    return out / "marked.usda", names


def _emit(record: dict) -> None:
    sys.stdout.write(json.dumps(record) + "\n")
    sys.stdout.flush()


def run(exported: Path, out: Path, samples: int | None, seed: int) -> dict:
    """Mark, bake, describe (see the module docstring); the result record."""
    import numpy as np

    from usdlightvol.errors import BakeError
    from usdlightvol.pipeline.bake import bake
    from usdlightvol.store import vdb
    from usdlightvol.usd import schema
    from usdlightvol.usd.volumes import LightVolume, as_resolution

    out.mkdir(parents=True, exist_ok=True)
    marked, names = mark(exported, out)
    if not names:
        raise BakeError(
            f"{exported}: no object is marked as a light volume (the custom property light_volume on an Empty)"
        )
    result = bake(
        str(marked),
        output=str(out / "lit.usda"),
        samples=samples,
        seed=seed,
        force=True,
        progress=lambda f, s: _emit({"progress": round(f, 4), "status": s}),
    )
    lit = Usd.Stage.Open(result.layer)
    volumes = []
    for v in result.volumes:
        data = vdb.read(v.vdb_file)
        world = np.linalg.inv(np.array(lit.GetPrimAtPath(v.path).GetAttribute(schema.WORLD_TO_LOCAL).Get()))
        vol = LightVolume(v.path, world, as_resolution(data["resolution"]))
        probes = vol.centres_world()[np.asarray(data["validity"]) > 0.5]
        volumes.append(
            {
                "path": v.path,
                "object": names.get(v.path, v.path.rsplit("/", 1)[-1]),
                "vdb": v.vdb_file,
                "resolution": list(vol.resolution),
                "world": world.tolist(),
                "error_L0": v.error_L0,
                "mean_L0": float(np.mean(v.mean_L0)),
                "probes": probes.round(6).tolist(),
            }
        )
    return {"layer": result.layer, "marked": str(marked), "atlas": result.atlas_file, "volumes": volumes}


def _cancel_on_signals() -> None:
    """SIGINT and SIGTERM raise KeyboardInterrupt here, whatever this process inherited: a
    child of a process that ignores SIGINT (a test runner's worker, some hosts) would otherwise
    ignore the add-on's cancel too; the bake then stops within one chunk and writes nothing."""

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt()

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)


def main(argv: list[str] | None = None) -> int:
    from usdlightvol.errors import BakeCancelled, BakeError

    _cancel_on_signals()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("exported", type=Path, help="the stage Blender exported")
    ap.add_argument("--out", type=Path, required=True, help="folder for marked.usda, lit.usda and the data files")
    ap.add_argument("--samples", type=int, default=None, help="a fixed count per voxel (default: adaptive to 1%%)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        _emit({"result": run(args.exported, args.out, args.samples, args.seed)})
        return 0
    except BakeCancelled as e:
        _emit({"error": str(e)})
        return 130
    except BakeError as e:
        _emit({"error": str(e)})
        return 1
    except KeyboardInterrupt:
        _emit({"error": "bake cancelled; nothing was written"})
        return 130


if __name__ == "__main__":
    sys.exit(main())
