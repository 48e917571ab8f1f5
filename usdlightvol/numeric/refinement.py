"""Where to put a volume's voxels: a coarse grid and finer boxes, from the measured error.

A layout is a parent grid R0 and, for levels k = 1..K, boxes of parent cells refined 2^k times
per axis.  error_of(grid) gives per pilot voxel the relative error a grid shows there
(interpolation_error.grid_error); summed over a brick (BRICK^3 parent cells) it gives the
brick's error E_b(k) at each level.  Each (brick, level) step saves E_b(k-1) - E_b(k) for
7 x 8^(k-1) x the brick's voxels; one sort of every step by saving per voxel orders the
refinements.  The first m steps are taken, the refined bricks of each level covered by boxes
(boxes.cover, by atlas cost), each level-k box cut to the level-(k-1) boxes it lies in (so a
finer box lies inside one coarser one and a runtime blends the two), and m is the largest whose
voxels fit the budget (or the smallest whose predicted error meets the target).  Parents 2, 4
and 8 times coarser than the pilot are tried, finest level FINEST x finer than the pilot; the
uniform grid of the budget wins unless a layout is predicted better (one with children by the
factor CHILDREN_MARGIN).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from usdlightvol.numeric import boxes as boxes_
from usdlightvol.numeric import neighbours

PILOT_SAMPLES = 64  # direction samples per voxel of the pilot a layout is planned from
PILOT_DEPTH = 1  # bounces of the pilot's paths: direct light, and light from directly lit surfaces
BRICK = 2  # parent cells per brick edge
DIVISORS = (2, 4, 8)  # parent grids this many times coarser than the pilot, per axis
FINEST = 2  # the finest level is this many times finer than the pilot
MIN_CELLS = 4  # parent cells per axis at least
CHILDREN_MARGIN = 0.7  # a layout with children is taken only when predicted this much better
MARGIN = 1  # bricks around the refined ones that a box also covers: its fade lies where it agrees


@dataclass
class Layout:
    """A parent grid and its refinements: boxes[k - 1] are level k's, in parent cells."""

    parent: tuple[int, int, int]
    boxes: list[list[boxes_.Box]] = field(default_factory=list)
    predicted: float = 0.0  # predicted mean relative interpolation error (valid voxels)

    @property
    def voxels(self) -> int:
        """Voxels of the parent and every box (padding not counted)."""
        n = int(np.prod(self.parent))
        for k, level in enumerate(self.boxes, start=1):
            n += sum(int(np.prod(box_resolution(lo, hi, k, self.parent))) for lo, hi in level)
        return n

    @property
    def texels(self) -> int:
        """Atlas texels of the parent and every box, one voxel of padding per side."""
        n = boxes_.cost((0, 0, 0), self.parent)
        for k, level in enumerate(self.boxes, start=1):
            n += sum(int(np.prod(np.add(box_resolution(lo, hi, k, self.parent), 2))) for lo, hi in level)
        return n


def box_resolution(lo, hi, k: int, parent) -> tuple[int, int, int]:
    """The grid of a level-k box [lo, hi) of parent cells: 2^k voxels per cell, and one voxel
    more beyond each face of the parent it reaches (pipeline/resolution.children: no fade there)."""
    r = np.subtract(hi, lo) * 2**k + (np.asarray(lo) == 0) + (np.asarray(hi) == np.asarray(parent))
    return int(r[0]), int(r[1]), int(r[2])


def uniform(pilot, budget: int) -> tuple[int, int, int]:
    """The pilot's grid scaled (same shape) to at most `budget` voxels, at least 1 per axis."""
    p = np.asarray(pilot, np.float64)
    s = (budget / p.prod()) ** (1.0 / 3.0)
    r = np.maximum(1, np.floor(p * s + 1e-9)).astype(int)
    return int(r[0]), int(r[1]), int(r[2])


def _brick_sums(err: np.ndarray, parent, n_valid: int) -> tuple[np.ndarray, np.ndarray]:
    """(per brick the error field summed over its pilot voxels / the valid voxels, parent
    cells per brick), on the brick grid of `parent`."""
    pilot = np.array(err.shape[:3])
    parent = np.asarray(parent)
    nb = -(-parent // BRICK)
    idx = [
        np.minimum(((np.arange(pilot[a]) + 0.5) * parent[a] / pilot[a]).astype(int) // BRICK, nb[a] - 1)
        for a in range(3)
    ]
    E = np.zeros(tuple(nb))
    np.add.at(E, np.ix_(idx[0], idx[1], idx[2]), err / max(1, n_valid))
    cells = [np.minimum(BRICK, parent[a] - BRICK * np.arange(nb[a])) for a in range(3)]
    V = cells[0][:, None, None] * cells[1][None, :, None] * cells[2][None, None, :]
    return E, V


def _dilated(mask: np.ndarray, n: int) -> np.ndarray:
    """mask ((nx, ny, nz)) grown by n cells in every direction (diagonals included)."""
    shape = (int(mask.shape[0]), int(mask.shape[1]), int(mask.shape[2]))
    for _ in range(n):
        grown = neighbours.box_sum(mask.ravel(order="F").astype(np.float64), shape)
        mask = grown.reshape(mask.shape, order="F") > 0
    return mask


def _layout(E: np.ndarray, V: np.ndarray, parent, levels: np.ndarray, K: int) -> Layout:
    """The boxes of a per-brick level map, nested level by level, and their predicted error
    (E: (bricks, K + 1), each brick's error at levels 0..K)."""
    parent = tuple(int(r) for r in parent)
    out: list[list[boxes_.Box]] = []
    shape = V.shape
    eff = np.zeros(shape, int)
    coarser: list[boxes_.Box] = []  # the previous level's boxes, in bricks
    for k in range(1, K + 1):
        mask = levels >= k
        if not mask.any():
            break
        found = boxes_.cover(_dilated(mask, MARGIN), scale=BRICK * 2**k)
        if k > 1:
            found = [b for a in found for p in coarser if (b := boxes_.intersect(a, p)) is not None]
        coarser = found
        eff[boxes_.covered(found, shape)] = k
        cells = [
            ((lo[0] * BRICK, lo[1] * BRICK, lo[2] * BRICK), tuple(min(h * BRICK, r) for h, r in zip(hi, parent)))
            for lo, hi in found
        ]
        out.append(cells)  # type: ignore[arg-type]
    for k in range(len(out) - 1, 0, -1):  # a coarser box that a finer one repeats is hidden by it: dropped
        out[k - 1] = [b for b in out[k - 1] if b not in out[k]]
    lay = Layout(parent, out)
    lay.predicted = float(np.take_along_axis(E.reshape(-1, K + 1), eff.reshape(-1, 1), axis=1).sum())
    return lay


def _candidate(measured, parent: np.ndarray, K: int, n_valid: int, budget: int, target: float) -> Layout:
    """The best layout over one parent grid with levels 1..K (see the module docstring)."""
    per_level = [_brick_sums(measured(parent * 2**k), parent, n_valid) for k in range(K + 1)]
    V = per_level[0][1]
    E = np.stack([e for e, _ in per_level], axis=-1)  # (bricks..., K + 1)
    k = np.arange(1, K + 1)
    gain = np.maximum(0.0, E[..., :-1] - E[..., 1:]).reshape(-1, K)
    extra = V.reshape(-1, 1) * (8.0**k - 8.0 ** (k - 1))[None, :]
    order = np.argsort(-(gain / extra).ravel(), kind="stable")
    brick = order // K

    def at(m: int) -> Layout:
        levels = np.bincount(brick[:m], minlength=V.size).reshape(V.shape)
        return _layout(E, V, parent, levels, K)

    lo, hi = 0, len(order)  # the largest m that fits (voxels grow with m)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if at(mid).voxels <= budget:
            lo = mid
        else:
            hi = mid - 1
    chosen = at(lo)
    if target > 0 and chosen.predicted <= target:
        lo2, hi2 = 0, lo  # the fewest steps that meet the target
        while lo2 < hi2:
            mid = (lo2 + hi2) // 2
            if at(mid).predicted <= target:
                hi2 = mid
            else:
                lo2 = mid + 1
        chosen = at(lo2)
    return chosen


def plan(
    error_of: Callable[[tuple[int, int, int]], np.ndarray], pilot, n_valid: int, budget: int, target: float = 0.0
) -> Layout:
    """The layout of at most `budget` voxels with the lowest predicted error (or the cheapest
    one predicted under `target`).  error_of(resolution) gives, per pilot voxel ((Px, Py,
    Pz)), the relative error a grid of that resolution shows (interpolation_error.grid_error);
    grids as fine as the pilot or finer are extrapolated from the finest coarser one by the
    square of the spacing (a grid cannot be measured against itself)."""
    pilot = np.array(pilot)

    def triple(r) -> tuple[int, int, int]:
        return int(r[0]), int(r[1]), int(r[2])

    def measured(res) -> np.ndarray:
        res = np.asarray(res)
        s = float(np.max(pilot / res))  # spacing / pilot spacing (largest axis)
        if s >= 1.5:
            return error_of(triple(res))
        two = np.maximum(1, np.round(pilot / 2)).astype(int)  # the finest measurable grid
        return error_of(triple(two)) * (s / float(np.max(pilot / two))) ** 2

    base = uniform(pilot, budget)
    best = Layout(base, [], float(measured(base).sum()) / max(1, n_valid))
    for d in DIVISORS:
        # an axis keeps MIN_CELLS cells (or the pilot's, if fewer): a parent 1 cell across is
        # constant along it, and a child's fade over it spans half the volume
        parent = np.maximum(np.minimum(pilot, MIN_CELLS), np.round(pilot / d)).astype(int)
        if np.prod(parent) > budget or np.all(parent == base):
            continue
        K = int(round(np.log2(d))) + int(round(np.log2(FINEST)))
        chosen = _candidate(measured, parent, K, n_valid, budget, target)
        # children must be predicted clearly better: the prediction does not see their fades,
        # their own clamp bands or their noise (measured: layouts predicted a little better than
        # the uniform grid of the budget came out worse, docs/measurements.md)
        margin = CHILDREN_MARGIN if chosen.boxes else 1.0
        better = chosen.predicted < margin * best.predicted
        if target > 0 and best.predicted <= target:
            better = chosen.predicted <= target and chosen.voxels < best.voxels
        if better:
            best = chosen
    return best
