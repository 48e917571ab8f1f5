"""Shared baked stages for the runtime tests (blending, export, shaders): baked once per
session at few samples, so the tests stay fast."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import usdlightvol
from tests.support.bench import cases
from usdlightvol.runtime import blend
from usdlightvol.store import atlas as atlas_io

_cache: dict[str, Path] = {}


def baked_overlap(folder: Path, moved: bool = True) -> Path:
    """samples/overlap baked at 64 samples into folder/lit.usda (the crate moved after the bake
    when moved); cached per folder."""
    key = f"{folder}:{moved}"
    if key not in _cache:
        mod = cases.sample_maker("make_overlap")
        src = folder / "overlap.usda"
        mod.make(src)
        out = folder / "lit.usda"
        usdlightvol.bake(str(src), output=str(out), samples=64, probes=False)
        if moved:
            mod.move_crate(str(out))
        _cache[key] = out
    return _cache[key]


def room_points(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n random points in the overlap sample's room and n random unit normals."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-2.0, 0.0, -2.0], [2.0, 3.0, 2.0], size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def synthetic(fields: list[tuple[np.ndarray, np.ndarray, tuple[int, int, int]]]) -> tuple[atlas_io.Atlas, list]:
    """An atlas of volumes given as (L0 (N, 3), L1 (N, 3, 3), resolution) and their uvw entries."""
    at = atlas_io.build([(f"/V{i}", res, L0, L1) for i, (L0, L1, res) in enumerate(fields)])
    return at, at.entries


def box_volume(entry, centre, size, **kw) -> blend.RuntimeVolume:
    """A RuntimeVolume for an axis-aligned box (stage units = metres) with atlas entry `entry`."""
    world = np.diag([*size, 1.0]).astype(np.float64)
    world[3, :3] = centre
    return blend.RuntimeVolume(
        path=kw.pop("path", "/V"),
        world_to_local=np.linalg.inv(world),
        uvw_min=np.array([e[0] for e in entry]),
        uvw_scale=np.array([e[1] for e in entry]),
        inv_edge=blend.inv_edge(world, 1.0, kw.pop("blend_width", 0.25)),
        **kw,
    )


# samples/tworooms with baked shadows, an overlapping and an additive volume (bench/cases.py)
baked_shadowed_rooms = cases.baked_shadowed_rooms


def two_room_points(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n random points inside the two rooms (both sides of the wall) and n random unit normals."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([-3.95, 0.05, -1.95], [3.95, 2.95, 1.95], size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
