"""Resolution from the lighting: a pilot bake, a layout, and the generated child volumes.

A volume with lightVolume:resolutionMode = "lighting" (or a bake's resolution_mode) is first
traced at its own grid (resolution or voxelsPerMeter) with few samples and short paths (the
pilot: refinement.PILOT_SAMPLES per voxel, refinement.PILOT_DEPTH bounces, no radiance cache); its values give, per
voxel, the interpolation error a coarser or finer grid would show there
(numeric/interpolation_error.py), and numeric/refinement.py chooses the coarse grid and the
finer boxes that spend the voxel budget where that error is.  The volume is then baked at the
coarse grid and each box becomes a child LightVolume under the volume's prim (its path
`<volume>/Lighting_L<k>_<i>`, lightVolume:generated = true), baked like any volume: its own VDB,
atlas islands, stats and error estimate.  A child lies inside its parent (and a level-k child
inside one level-(k-1) child), is smaller, and has the same weight, so a runtime (evaluate, the
shader include) takes it first and fades it over the coarser one within its smoothBlending
(one child voxel; a box at a face of the volume reaches one child voxel beyond it, so it is not blended at the walls): moving the volume moves its children, which are its namespace children.
A child uses its parent's light links and its parent's radiance cache (built from the volume's
own grid, so a farm worker, which reads the stage, builds the same one).

Deterministic for the seed: the pilot's streams are the volume's own (its prim path), so a
farm bake and a local one make the same layout.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable

import numpy as np

from usdlightvol.numeric import interpolation_error, refinement
from usdlightvol.pipeline.assembly import Assembly, Recipe
from usdlightvol.pipeline.results import BakedVolume, traced_volume
from usdlightvol.pipeline.workunits import Stopping
from usdlightvol.scene.scene import Scene
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.generated import CHILD_PREFIX
from usdlightvol.usd.volumes import LightVolume

log = logging.getLogger("usdlightvol")


@dataclasses.dataclass
class Refined:
    """What a "lighting" volume became: its coarse grid, children, and the plan's numbers."""

    path: str
    pilot: tuple[int, int, int]
    layout: refinement.Layout
    budget: int
    pilot_seconds: float = 0.0
    reused: bool = False  # the earlier bake's layout (same inputs): no pilot

    def record(self) -> dict:
        """What BakeResult.layouts and --json report of it."""
        lay = self.layout
        return {
            "path": self.path,
            "pilot": list(self.pilot),
            "parent": list(lay.parent),
            "children": sum(len(level) for level in lay.boxes),
            "levels": len(lay.boxes),
            "voxels": lay.voxels,
            "budget": self.budget,
            "texels": lay.texels,
            "predicted_error": lay.predicted,
            "pilot_seconds": self.pilot_seconds,
            "reused": self.reused,
        }

    def summary(self) -> str:
        """'16x16x16 pilot -> 8x8x8 + 3 children, 1,800 of 2,048 voxels (predicted 1.2%)'."""
        lay = self.layout
        n = sum(len(level) for level in lay.boxes)
        return (
            f"{self.path}: pilot {'x'.join(map(str, self.pilot))} -> {'x'.join(map(str, lay.parent))} + {n} "
            f"child volume{'s' if n != 1 else ''}, {lay.voxels:,} of {self.budget:,} voxels, {lay.texels:,} atlas "
            f"texels (predicted interpolation error {lay.predicted:.2%})"
        )


def children(vol: LightVolume, layout: refinement.Layout, meters_per_unit: float) -> list[LightVolume]:
    """The child volumes of a layout: world matrices inside `vol` (its local [-0.5, 0.5]^3
    mapped to each box), resolution = parent cells x 2^level, fade (smoothBlending) = one of
    the child's voxels.  A box that reaches a face of the parent reaches one child voxel
    beyond it: a runtime fades a volume at each of its faces where a second one contains the
    point, so there the fade lies outside the parent and the child is whole up to the parent's
    face (where shaders sample walls), not blended with the coarse grid."""
    parent = np.array(layout.parent, np.float64)
    out: list[LightVolume] = []
    for k, level in enumerate(layout.boxes, start=1):
        step = 1.0 / 2**k  # a child voxel, in parent cells
        for i, (lo, hi) in enumerate(level):
            lo_c = np.array(lo, np.float64) - step * (np.array(lo) == 0)
            hi_c = np.array(hi, np.float64) + step * (np.array(hi) == parent)
            a, b = lo_c / parent - 0.5, hi_c / parent - 0.5
            local = np.diag(np.append(b - a, 1.0))
            local[3, :3] = (a + b) / 2
            res = refinement.box_resolution(lo, hi, k, layout.parent)
            world = local @ vol.world
            voxel_m = float(np.min(np.linalg.norm(world[:3, :3], axis=1) / np.array(res))) * meters_per_unit
            out.append(
                LightVolume(
                    f"{vol.path}/{CHILD_PREFIX}{k}_{i}",
                    world,
                    (res[0], res[1], res[2]),
                    True,
                    parent=vol.path,
                    smooth_blending=voxel_m,
                    pilot=None,
                )
            )
    return out


LAYOUT_RECORD = "lightVolume:stats:layout"  # the layout and its key, JSON, on a laid-out volume


def layout_key(inputs_hash: str, budget: int, target: float) -> str:
    """The key of a layout's inputs: the volume's inputs hash as read (scene, lights, volume,
    options), its budget and target, and what the pilot and the planner are."""
    text = (
        f"{inputs_hash} budget={budget} target={target!r} pilot={refinement.PILOT_SAMPLES},{refinement.PILOT_DEPTH} "
        f"margin={refinement.CHILDREN_MARGIN} cells={refinement.MIN_CELLS} brick={refinement.BRICK}"
    )
    return hashlib.blake2b(text.encode(), digest_size=16, person=b"usdlvlay").hexdigest()


def layout_record(key: str, layout: refinement.Layout) -> str:
    """What a laid-out volume records of its layout (LAYOUT_RECORD): its key and the boxes."""
    return json.dumps({"key": key, "parent": list(layout.parent), "boxes": layout.boxes, "predicted": layout.predicted})


def recorded_layout(text: str | None, key: str) -> refinement.Layout | None:
    """The layout an earlier bake recorded, when it was made for the same key (else None)."""
    try:
        rec = json.loads(text) if text else None
    except ValueError:
        return None
    if not isinstance(rec, dict) or rec.get("key") != key:
        return None
    boxes = [[(tuple(lo), tuple(hi)) for lo, hi in level] for level in rec["boxes"]]
    return refinement.Layout(tuple(rec["parent"]), boxes, float(rec.get("predicted", 0.0)))  # type: ignore[arg-type]


def _measured(pilot: BakedVolume) -> Callable[[tuple[int, int, int]], np.ndarray]:
    """refinement.plan's error_of for a pilot: interpolation_error.grid_error, once per grid."""
    assert pilot.res is not None  # traced now
    se_L0 = pilot.res.se_L0

    @functools.cache
    def error_of(grid: tuple[int, int, int]) -> np.ndarray:
        return interpolation_error.grid_error(pilot.L0, pilot.L1, se_L0, pilot.valid, pilot.vol.resolution, grid)

    return error_of


def refine(
    scene: Scene,
    recipe: Recipe,
    threads: int | None,
    mode: str | None,
    budget: int | None,
    trace: Callable[[Assembly, list[LightVolume], Stopping], dict],
    skip: set[str] = frozenset(),  # type: ignore[assignment]
    keys: dict[str, str] | None = None,
    earlier: dict[str, str | None] | None = None,
) -> tuple[list[Refined], Tracer | None]:
    """Lay out every "lighting" volume of the scene but those in `skip`: pilot, plan, coarse
    grid, children (added to scene.volumes after their parent).  `trace(asm, volumes,
    stopping)` traces volumes on an assembly (the bake's tracing, with its progress and
    cancel).  keys: per volume the key of its layout's inputs (the volume as read, the scene,
    the options, the budget); earlier: per volume the LAYOUT_RECORD of an earlier bake: one made
    for the same key is used again, without a pilot.  Returns what was done and the pilot's
    tracer (None: no pilot traced)."""
    laid = [v for v in scene.volumes if v.laid_out(mode) and v.path not in skip]
    if not laid:
        return [], None
    keys, earlier = keys or {}, earlier or {}
    again = {
        v.path: lay for v in laid if (lay := recorded_layout(earlier.get(v.path), keys.get(v.path, ""))) is not None
    }
    todo = [v for v in laid if v.path not in again]
    pilot_recipe = dataclasses.replace(
        recipe,
        samples=refinement.PILOT_SAMPLES,
        max_depth=refinement.PILOT_DEPTH,
        cache=False,
        adaptive=False,
        target_error=None,
        cache_target=None,
    )
    asm = Assembly(scene, pilot_recipe, threads) if todo else None
    t0 = time.perf_counter()
    traced = trace(asm, todo, Stopping(target_error=None, deadline=None, max_samples=None)) if asm else {}
    seconds = time.perf_counter() - t0
    done: list[Refined] = []
    added: dict[str, list[LightVolume]] = {}
    mpu = scene.meters_per_unit
    for vol in laid:
        if vol.path in again:  # the earlier bake's layout, for the same inputs: no pilot
            layout = again[vol.path]
            vol.pilot, vol.resolution = vol.resolution, layout.parent
            vol.layout_record = earlier[vol.path]
            added[vol.path] = children(vol, layout, mpu)
            done.append(Refined(vol.path, vol.pilot, layout, vol.budget_voxels(budget), 0.0, reused=True))
            continue
        pilot, _ = traced_volume(vol, traced[vol.path], None)  # inside geometry filled, as the bake does
        want = vol.budget_voxels(budget)
        layout = refinement.plan(_measured(pilot), vol.resolution, int(pilot.valid.sum()), want, vol.target)
        vol.pilot, vol.resolution = vol.resolution, layout.parent
        vol.layout_record = layout_record(keys.get(vol.path, ""), layout)
        added[vol.path] = children(vol, layout, mpu)
        done.append(Refined(vol.path, vol.pilot, layout, want, seconds / len(todo)))
    volumes: list[LightVolume] = []
    for v in scene.volumes:
        volumes.append(v)
        volumes += added.get(v.path, [])
    scene.volumes[:] = volumes
    return done, (asm.tracer if asm is not None else None)
