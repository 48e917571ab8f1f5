"""Authoring the bake's results into a layer, and atomic file writes.

Attributes are authored with the Sdf API (one change block) as overs in the target layer.
Every file is first written to a temporary name in its final folder and renamed only when the
whole bake has succeeded; files it replaces are kept aside until every rename has worked and
are put back if one fails, so a failed or interrupted bake leaves the input and any earlier
results as they were and no partial output behind.
"""
from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Vt

from . import schema
from .errors import BakeError


class AtomicFiles:
    """with AtomicFiles() as files: tmp = files.reserve(final) ... ; renamed on success."""

    def __init__(self):
        self.pending: list[tuple[Path, Path]] = []

    def reserve(self, final: str | Path) -> str:
        final = Path(final)
        tmp = final.with_name(f".{final.stem}.tmp-{uuid.uuid4().hex[:8]}{final.suffix}")
        self.pending.append((tmp, final))
        return str(tmp)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            self._cleanup()
            return False
        replaced: list[tuple[Path, Path | None]] = []      # (final, backup of what it replaced)
        try:
            for tmp, final in self.pending:                 # data files first, the layer last
                if not tmp.exists():
                    raise BakeError(f"{final}: nothing was written")
                backup = None
                if final.exists():
                    backup = final.with_name(f".{final.name}.bak-{uuid.uuid4().hex[:8]}")
                    os.replace(final, backup)
                replaced.append((final, backup))
                os.replace(tmp, final)
        except (OSError, BakeError) as e:
            for final, backup in reversed(replaced):        # put every earlier file back
                try:
                    if backup is not None:
                        os.replace(backup, final)
                    else:
                        final.unlink(missing_ok=True)
                except OSError:
                    pass
            self._cleanup()
            if isinstance(e, BakeError):
                raise
            raise BakeError(f"{e.filename or ''}: cannot write: {e.strerror}") from None
        for _, backup in replaced:
            if backup is not None:
                backup.unlink(missing_ok=True)
        return False

    def _cleanup(self):
        for tmp, _ in self.pending:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass


def relative_asset(target: str | Path, layer_dir: str | Path) -> str:
    rel = os.path.relpath(Path(target).resolve(), Path(layer_dir).resolve())
    rel = rel.replace(os.sep, "/")
    return rel if rel.startswith(".") else "./" + rel


def _value(type_name: Sdf.ValueTypeName, value):
    if type_name == Sdf.ValueTypeNames.Matrix4d:
        return Gf.Matrix4d(*[list(map(float, row)) for row in np.asarray(value).reshape(4, 4)])
    if type_name == Sdf.ValueTypeNames.Float3Array:
        return Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in value])
    if type_name == Sdf.ValueTypeNames.Int3:
        return Gf.Vec3i(*map(int, value))
    if type_name == Sdf.ValueTypeNames.Float3:
        return Gf.Vec3f(*map(float, value))
    if type_name == Sdf.ValueTypeNames.Asset:
        return Sdf.AssetPath(value)
    return value


def author_volume(layer: Sdf.Layer, prim_path: str, values: dict) -> None:
    """values: attribute name -> (Sdf.ValueTypeName, value), authored as custom=False attrs."""
    spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(prim_path))
    for name, (type_name, value) in values.items():
        attr = spec.attributes.get(name)
        if attr is None:
            attr = Sdf.AttributeSpec(spec, name, type_name)
        attr.default = _value(type_name, value)


def volume_values(*, world: np.ndarray, resolution, atlas_asset: str, vdb_asset: str, uvw, samples: int,
                  rays: int, seconds: float, invalid: int, mean_l0, error: tuple[float, float]) -> dict:
    T = Sdf.ValueTypeNames
    return {
        schema.BAKED_RESOLUTION: (T.Int3, resolution),
        schema.WORLD_TO_LOCAL: (T.Matrix4d, np.linalg.inv(world)),
        schema.ATLAS_FILE: (T.Asset, atlas_asset),
        schema.UVW_MIN: (T.Float3Array, [u[0] for u in uvw]),
        schema.UVW_SCALE: (T.Float3Array, [u[1] for u in uvw]),
        schema.VDB_FILE: (T.Asset, vdb_asset),
        schema.STAT_SAMPLES: (T.Int, int(samples)),
        schema.STAT_RAYS: (T.Int64, int(rays)),
        schema.STAT_SECONDS: (T.Double, float(seconds)),
        schema.STAT_INVALID: (T.Int, int(invalid)),
        schema.STAT_MEAN_L0: (T.Float3, mean_l0),
        schema.STAT_ERROR_L0: (T.Float, float(error[0])),
        schema.STAT_ERROR_L1: (T.Float, float(error[1])),
    }
