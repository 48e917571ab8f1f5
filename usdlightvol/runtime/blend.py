"""Many volumes at a point, as the reference system's shader blends them (no USD here).

Order: additive volumes first, then regular ones; each group by weight, highest first (ties:
the smaller volume in world space first, then the prim path).  At a point p:

- additive volumes containing p are summed, at most `max_overdraw` of them (default 4, the
  first in that order);
- of the regular volumes containing p, the first two in that order, A and B, are blended:
  A * mask + B * (1 - mask), mask = prod over axes of saturate(distance from p to A's nearer
  face, in metres / A's smoothBlending); with only A, A itself (no fade: the fallback outside
  every volume is 0, and a lone volume fading into it would darken walls on its faces);
- outside every volume the volumes give 0 (point light volumes still add);
- a volume at colour x intensity 0 takes no part anywhere (the reference system skips it; it
  is not a black hole over the volumes below it).

Baked point-light shadow masks (shadowatlas.py) blend with the same weights as the SH over the
regular volumes (a volume without a mask counts as 1); additive volumes carry no masks, and
where the regular weights sum to less than 1 (outside every regular volume) the rest is 1.

Each volume's sample is the trilinear atlas read at uvw = uvwMin + saturate(local + 0.5) *
uvwScale (per texture), its L1 rotated by `rotation` (row vectors: L1_world = L1 @ rotation,
rotation = inverse(baked rotation) @ current rotation), both times colour x intensity.
Points map to local space through the *current* inverse world matrix.  Inside means every
|local| <= 0.5 + INSIDE_TOLERANCE.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdlightvol.numeric.trilinear import sample_trilinear  # noqa: F401  (re-exported)
from usdlightvol.store import atlas as atlas_io

INSIDE_TOLERANCE = 1e-4  # local units: surfaces on a face do not flicker in and out
MAX_OVERDRAW = 4


@dataclass
class RuntimeVolume:
    """One volume as a runtime sees it (stage units, row-vector matrices as Gf)."""

    path: str
    world_to_local: np.ndarray  # (4, 4) current world -> [-0.5, 0.5]^3
    uvw_min: np.ndarray  # (3, 3) per texture
    uvw_scale: np.ndarray  # (3, 3) per texture
    colour: np.ndarray = field(default_factory=lambda: np.ones(3))  # colour x intensity
    weight: float = 0.0
    additive: bool = False
    inv_edge: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))  # per local axis:
    #                                       1 / (smoothBlending in local units); inf = hard edge
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # L1_world = L1 @ rotation
    atlas: int = 0  # index into the atlas images
    shadow_uvw: tuple[np.ndarray, np.ndarray] | None = None  # (uvwMin, uvwScale) of its mask

    @property
    def world_volume(self) -> float:
        """Volume in stage units^3."""
        return 1.0 / abs(float(np.linalg.det(self.world_to_local[:3, :3])))


def inv_edge(world: np.ndarray, meters_per_unit: float, smooth_blending_m: float) -> np.ndarray:
    """Per local axis 1 / (blend width in local units): axis length (m) / smoothBlending (m)."""
    metres = np.linalg.norm(np.asarray(world, np.float64)[:3, :3], axis=1) * meters_per_unit
    if smooth_blending_m <= 0:
        return np.full(3, np.inf)
    return metres / smooth_blending_m


def rotation_of(matrix: np.ndarray) -> np.ndarray:
    """The orthogonal factor Q of a row-vector 3x3 (or 4x4) matrix M3 = S Q (polar
    decomposition by SVD): the rotation (a reflection for a mirrored volume) that a direction
    in local space undergoes, with scale and shear removed."""
    m = np.asarray(matrix, np.float64)[:3, :3]
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def order(volumes: list[RuntimeVolume]) -> list[int]:
    """Indices in shader order: additive first, then by weight (highest first), then smaller."""
    return sorted(
        range(len(volumes)),
        key=lambda i: (not volumes[i].additive, -volumes[i].weight, volumes[i].world_volume, volumes[i].path),
    )


def edge_mask(local: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """prod over axes of saturate(distance to the nearer face / blend width); local (N, 3)."""
    dist = np.minimum(local + 0.5, 0.5 - local)
    with np.errstate(invalid="ignore"):
        f = np.where(np.isinf(inv), 1.0, np.clip(dist * np.where(np.isinf(inv), 0.0, inv), 0.0, 1.0))
    return np.prod(f, axis=1)


def sample_volume(v: RuntimeVolume, image: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) of one volume at local points: atlas read, rotation, tint."""
    rel = np.clip(local + 0.5, 0.0, 1.0)
    tex = [sample_trilinear(image, v.uvw_min[t] + rel * v.uvw_scale[t]) for t in range(3)]
    L0, L1 = atlas_io.untextures(*tex)
    L1 = L1 @ v.rotation
    return L0 * v.colour, L1 * v.colour[:, None]


def sample_mask(v: RuntimeVolume, image: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(N, 4) baked-shadow channels of one volume at local points (ones without a mask)."""
    if v.shadow_uvw is None:
        return np.ones((len(local), 4))
    rel = np.clip(local + 0.5, 0.0, 1.0)
    return np.clip(sample_trilinear(image, v.shadow_uvw[0] + rel * v.shadow_uvw[1]), 0.0, 1.0)


def volume_sh(
    volumes: list[RuntimeVolume],
    images: list[np.ndarray],
    points: np.ndarray,
    max_overdraw: int = MAX_OVERDRAW,
    shadows: bool = False,
):
    """(L0 (N, 3), L1 (N, 3, 3)) of the volumes at world points (N, 3), blended as above; with
    shadows, also the (N, 4) blended baked-shadow channels."""
    n = len(points)
    L0 = np.zeros((n, 3))
    L1 = np.zeros((n, 3, 3))
    S = np.zeros((n, 4))  # shadow channels, weighted as the SH
    covered = np.zeros(n)  # the regular weights summed
    if not volumes or not n:
        return (L0, L1, np.ones((n, 4))) if shadows else (L0, L1)
    idx = order(volumes)
    locals_ = [points @ volumes[i].world_to_local[:3, :3] + volumes[i].world_to_local[3, :3] for i in idx]
    # a volume at colour x intensity 0 takes no part (skipped, as the reference system does)
    lit = np.array([bool(np.any(volumes[i].colour != 0)) for i in idx])
    inside = np.array([np.all(np.abs(l) <= 0.5 + INSIDE_TOLERANCE, axis=1) for l in locals_]).reshape(len(idx), n)
    inside &= lit[:, None]
    additive = np.array([volumes[i].additive for i in idx], bool)
    count = np.cumsum(inside & additive[:, None], axis=0)
    regular_rank = np.cumsum(inside & ~additive[:, None], axis=0)
    mask_first = np.ones(n)  # edge mask of each point's first regular volume
    for k, i in enumerate(idx):
        v = volumes[i]
        if v.additive:
            take = inside[k] & (count[k] <= max_overdraw)
            if take.any():
                l0, l1 = sample_volume(v, images[v.atlas], locals_[k][take])
                L0[take] += l0
                L1[take] += l1
            continue
        first = inside[k] & (regular_rank[k] == 1)
        second = inside[k] & (regular_rank[k] == 2)
        if first.any():
            # a first volume fades over a second one where there is one; alone it is whole
            has_b = regular_rank[-1][first] >= 2
            mask_first[first] = np.where(has_b, edge_mask(locals_[k][first], v.inv_edge), 1.0)
        for sel, w in ((first, mask_first), (second, 1.0 - mask_first)):
            if sel.any():
                l0, l1 = sample_volume(v, images[v.atlas], locals_[k][sel])
                L0[sel] += l0 * w[sel][:, None]
                L1[sel] += l1 * w[sel][:, None, None]
                if shadows:
                    S[sel] += sample_mask(v, images[v.atlas], locals_[k][sel]) * w[sel][:, None]
                    covered[sel] += w[sel]
    if shadows:
        return L0, L1, S + (1.0 - covered)[:, None]
    return L0, L1
