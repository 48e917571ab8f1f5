"""Covering the marked cells of a 3D grid with few boxes that cost few atlas texels.

A box is a pair (lo, hi) of int triples, half-open, in grid cells (axis order x, y, z).  Its
cost is what its atlas island costs: prod(extent * scale + 2 * pad) texels, `scale` voxels per
cell along each axis and one voxel of padding per side.  `cover` starts from the marked cells'
bounding box and splits a box by the plane that lowers the summed cost most (each part shrunk
to the marked cells it holds), as long as a split lowers it: a kd-tree by cost, so an L-shaped
region becomes two boxes and a compact one stays one (its padding paid once).
"""

from __future__ import annotations

import numpy as np

Box = tuple[tuple[int, int, int], tuple[int, int, int]]


def cost(lo, hi, scale: int = 1, pad: int = 1) -> int:
    """Atlas texels of the box [lo, hi) with `scale` voxels per cell and `pad` per side."""
    ext = np.subtract(hi, lo) * int(scale) + 2 * int(pad)
    return int(np.prod(ext))


def _tight(mask: np.ndarray, lo, hi) -> Box | None:
    """The bounding box of the marked cells inside [lo, hi) (None: none marked)."""
    sub = mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    if not sub.any():
        return None
    out_lo, out_hi = [], []
    for a in range(3):
        other = tuple(b for b in range(3) if b != a)
        idx = np.flatnonzero(sub.any(axis=other))
        out_lo.append(int(lo[a] + idx[0]))
        out_hi.append(int(lo[a] + idx[-1] + 1))
    return (out_lo[0], out_lo[1], out_lo[2]), (out_hi[0], out_hi[1], out_hi[2])


def cover(mask: np.ndarray, scale: int = 1, pad: int = 1) -> list[Box]:
    """Boxes whose union holds every marked cell of `mask` (bool, (nx, ny, nz)), disjoint,
    chosen to lower their summed cost (see the module's docstring)."""
    mask = np.asarray(mask, bool)
    first = _tight(mask, (0, 0, 0), mask.shape)
    if first is None:
        return []
    done: list[Box] = []
    todo = [first]
    while todo:
        lo, hi = todo.pop()
        whole = cost(lo, hi, scale, pad)
        best: tuple[int, Box, Box] | None = None
        for a in range(3):
            for p in range(lo[a] + 1, hi[a]):
                left_hi = tuple(p if b == a else hi[b] for b in range(3))
                right_lo = tuple(p if b == a else lo[b] for b in range(3))
                left, right = _tight(mask, lo, left_hi), _tight(mask, right_lo, hi)
                if left is None or right is None:
                    continue
                c = cost(*left, scale, pad) + cost(*right, scale, pad)
                if c < whole and (best is None or c < best[0]):
                    best = (c, left, right)
        if best is None:
            done.append((lo, hi))
        else:
            todo += [best[1], best[2]]
    return sorted(done)


def intersect(a: Box, b: Box) -> Box | None:
    """The common part of two boxes (None when they do not overlap)."""
    lo = tuple(max(x, y) for x, y in zip(a[0], b[0]))
    hi = tuple(min(x, y) for x, y in zip(a[1], b[1]))
    if any(h <= l for l, h in zip(lo, hi)):
        return None
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


def covered(boxes: list[Box], shape) -> np.ndarray:
    """bool array of `shape`: the cells inside any of the boxes."""
    out = np.zeros(shape, bool)
    for lo, hi in boxes:
        out[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = True
    return out
