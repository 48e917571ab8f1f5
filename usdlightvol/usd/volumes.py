"""Light volumes read from prims with LightVolumeAPI: transform, resolution, voxel centres.

A volume is the unit cube [-0.5, 0.5]^3 of its prim's local space.  Voxel (i, j, k) of
resolution R has its local centre ((i, j, k) + 0.5) / R - 0.5; flat index i + Rx (j + Ry k)
(x fastest).  Matrices are 4x4 float64 in USD's row-vector convention: p_world = [p, 1] @ M.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import SupportsInt

import numpy as np
from pxr import Usd, UsdGeom

from usdlightvol.errors import BakeError
from usdlightvol.usd import schema

MAX_VOXELS = 64_000_000  # refuse larger bakes up front (about 3.6 GB of float64 accumulators)
LARGE_VOLUME_METRES = 500.0  # a volume side beyond this, refused as too many voxels, hints at units


def as_resolution(values: Iterable[SupportsInt]) -> tuple[int, int, int]:
    """(Rx, Ry, Rz) as Python ints from three numbers (a USD int3, an array, a list)."""
    rx, ry, rz = (int(v) for v in values)
    return rx, ry, rz


@dataclass
class LightVolume:
    """One volume to bake: its prim path, world matrix, resolution and bake flag; with
    resolutionMode "lighting" its budget (pipeline/resolution.py turns it into a coarse grid
    and generated children, which carry their parent's path)."""

    path: str
    world: np.ndarray  # (4, 4) local -> world, row-vector convention
    resolution: tuple[int, int, int]
    bake: bool = True
    mode: str = "uniform"  # lightVolume:resolutionMode
    budget: int = 0  # lightVolume:voxelBudget (0: a quarter of the grid)
    target: float = 0.0  # lightVolume:targetRuntimeError (0: spend the budget)
    parent: str | None = None  # a generated child: the volume it refines
    smooth_blending: float | None = None  # a generated child's edge fade (metres)
    pilot: tuple[int, int, int] | None = None  # a laid-out volume: its grid as read (the pilot's)
    layout_record: str | None = None  # a laid-out volume: its layout as recorded (pipeline/resolution.py)

    def laid_out(self, mode: str | None = None) -> bool:
        """Whether the bake lays it out by the lighting (a bake's `mode` override, else its own)."""
        return self.bake and self.parent is None and (mode or self.mode) == "lighting"

    def budget_voxels(self, override: int | None = None) -> int:
        """Its voxel budget when laid out: the bake's override, lightVolume:voxelBudget, or (0)
        a quarter of its grid; at least 1."""
        b = self.budget if override is None else int(override)
        return max(1, b if b > 0 else self.voxel_count // 4)

    @property
    def source(self) -> str:
        """The prim path whose inputs apply: the parent of a generated child, else its own."""
        return self.parent or self.path

    @property
    def voxel_count(self) -> int:
        """Rx * Ry * Rz."""
        return int(np.prod(self.resolution))

    @property
    def voxel_edge(self) -> float:
        """The shortest edge of a voxel (stage units)."""
        return float(np.min(np.linalg.norm(self.world[:3, :3], axis=1) / np.array(self.resolution, np.float64)))

    def centres_local(self) -> np.ndarray:
        """(N, 3) voxel centres in the volume's [-0.5, 0.5]^3, flat order x fastest."""
        rx, ry, rz = self.resolution
        k, j, i = np.meshgrid(np.arange(rz), np.arange(ry), np.arange(rx), indexing="ij")
        ijk = np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.float64)
        return (ijk + 0.5) / np.array(self.resolution, np.float64) - 0.5

    def centres_world(self) -> np.ndarray:
        """(N, 3) voxel centres in world space (stage units), flat order x fastest."""
        return transform_points(self.centres_local(), self.world)

    def index_to_world(self) -> np.ndarray:
        """(4, 4) matrix taking voxel index (i, j, k) to its world-space centre."""
        r = np.array(self.resolution, np.float64)
        m = np.diag(np.append(1.0 / r, 1.0))
        m[3, :3] = 0.5 / r - 0.5
        return m @ self.world

    def world_to_local(self) -> np.ndarray:
        """(4, 4) inverse of the world matrix: world -> the volume's [-0.5, 0.5]^3."""
        return np.linalg.inv(self.world)

    def axis_lengths(self) -> np.ndarray:
        """World length (stage units) of each local unit axis."""
        return np.linalg.norm(self.world[:3, :3], axis=1)


def slug(prim_path: str) -> str:
    """A file-name-safe form of a prim path: /World/Vol -> World_Vol."""
    return prim_path.strip("/").replace("/", "_") or "root"


def transform_points(p: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N, 3) points through a (4, 4) row-vector matrix: [p, 1] @ m."""
    return p @ m[:3, :3] + m[3, :3]


def gf_to_numpy(m) -> np.ndarray:
    """A Gf.Matrix4d as a (4, 4) float64 array (same row-vector layout)."""
    return np.array(m, dtype=np.float64).reshape(4, 4)


def read_volume(prim: Usd.Prim, xform_cache: UsdGeom.XformCache, meters_per_unit: float) -> LightVolume:
    """A LightVolume from one prim; BakeError naming the prim for a bad transform or resolution."""
    path = str(prim.GetPath())
    if not prim.IsA(UsdGeom.Xformable):
        raise BakeError(f"{path}: LightVolumeAPI needs an Xformable prim, got {prim.GetTypeName() or 'typeless'}")
    world = gf_to_numpy(xform_cache.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(world)):
        raise BakeError(f"{path}: world transform is not finite")
    det = np.linalg.det(world[:3, :3])
    lengths = np.linalg.norm(world[:3, :3], axis=1)
    if not (abs(det) > 1e-12 * max(lengths.prod(), 1e-300)) or np.any(lengths <= 0):
        raise BakeError(f"{path}: volume has zero scale on an axis (singular transform)")
    if schema.get_input(prim, schema.ADAPTIVE):
        vpm = float(schema.get_input(prim, schema.VOXELS_PER_METER))
        if not np.isfinite(vpm) or vpm <= 0:
            raise BakeError(f"{path}: {schema.VOXELS_PER_METER} must be > 0, got {vpm}")
        metres = lengths * meters_per_unit
        res = np.maximum(1, np.round(metres * vpm))
    else:
        res = np.array(list(schema.get_input(prim, schema.RESOLUTION)), dtype=np.float64)
        if res.shape != (3,) or not np.all(np.isfinite(res)) or np.any(res < 1):
            raise BakeError(f"{path}: {schema.RESOLUTION} must be three integers >= 1, got {tuple(res)}")
    if np.prod(res) > MAX_VOXELS:
        gb = np.prod(res) * 8 * 30 / 1e9
        shown = " x ".join(str(int(r)) if r < 1e6 else f"{r:.3g}" for r in res)  # never 30-digit numbers
        size = f"{np.prod(res):.3g} voxels (about {gb:.3g} GB to bake), over the limit of {MAX_VOXELS:,}"
        if not schema.get_input(prim, schema.ADAPTIVE):
            raise BakeError(f"{path}: {schema.RESOLUTION} {shown} is {size}")
        metres = lengths * meters_per_unit
        hint = (
            f"; a side of {metres.max():.3g} m suggests the geometry is not in the units metersPerUnit "
            f"= {meters_per_unit:g} says (centimetres: 0.01, inches: 0.0254)"
            if metres.max() > LARGE_VOLUME_METRES
            else ""
        )
        raise BakeError(
            f"{path}: resolution {shown} from {schema.VOXELS_PER_METER} = {vpm:g} over its "
            f"{' x '.join(f'{m:.3g}' for m in metres)} m is {size}; lower {schema.VOXELS_PER_METER} or set "
            f"{schema.RESOLUTION} (with {schema.ADAPTIVE} = false){hint}"
        )
    return LightVolume(
        path,
        world,
        as_resolution(res),
        bool(schema.get_input(prim, schema.BAKE)),
        str(schema.get_input(prim, schema.RESOLUTION_MODE)),
        int(schema.get_input(prim, schema.VOXEL_BUDGET)),
        float(schema.get_input(prim, schema.TARGET_RUNTIME_ERROR)),
    )


def voxel_centres(vol: LightVolume, start: int, stop: int, origin: np.ndarray) -> np.ndarray:
    """(n, 3) centres of voxels [start, stop) in the bake frame (world - origin), computed
    elementwise so that any range gives bit-identical values for the same voxel."""
    rx, ry, rz = (int(r) for r in vol.resolution)
    idx = np.arange(start, stop, dtype=np.int64)
    ijk = np.stack([idx % rx, (idx // rx) % ry, idx // (rx * ry)], axis=1).astype(np.float64)
    local = (ijk + 0.5) / np.array([rx, ry, rz], np.float64) - 0.5
    m = np.asarray(vol.world, np.float64)
    world = local[:, 0:1] * m[0, :3] + local[:, 1:2] * m[1, :3] + local[:, 2:3] * m[2, :3] + m[3, :3]
    return world - np.asarray(origin, np.float64)
