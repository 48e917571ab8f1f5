"""Probes inside geometry: detection from back-face hits, and filling from valid neighbours.

Which back faces say "inside".  A ray from a probe that first meets the back of single-sided
geometry either left a solid (the probe is inside it) or passed behind an open surface such as
a card (a backplane behind a RectLight, a leaf, a sign).  The two are told apart per prim:

- a prim whose triangles form closed, consistently oriented surfaces (edge-manifold: after
  welding vertices at equal positions, every directed edge a->b has exactly one b->a and none
  repeats; see `closed_triangles`) has an inside: back-face hits on it are inside evidence;
- back faces of open prims count only when they surround the probe: at least
  ENCLOSED_FRACTION of all directions end on back faces.  A flat card covers at most half of the
  sphere (less from any point not on its plane), so a probe next to one is never marked, while
  a probe inside a box built from separate quads, or missing its bottom face and standing on a
  floor, still is (the latter from about a tenth of its height above the floor up: lower, the
  floor's front faces fill most of the lower half of the sphere).

- back faces of open prims also count when the probe sees almost nothing else: some back face
  and at most BEHIND_FRONT_FRACTION of its directions on a front face (the rest escape). Such a
  probe is behind the scene's cards: the outer shell of a volume drawn larger than a room built
  of single-sided walls, or the space under a single-sided ground. Before this rule it was a
  valid probe reading exactly 0 (7,562 voxels of the shader ball's volume). Such a probe is
  traced (light may reach it: a probe under a card in the open sun is lit) and becomes invalid
  only if nothing did (`invalid_after`). A probe next to a card that also sees the rest of the
  scene keeps its light, as before.

- a probe squeezed into a gap narrower than its voxel (between a chess piece's base and the
  board, under a sofa): at least SQUEEZED_FRACTION of its directions hit a surface within
  SQUEEZE_DISTANCE voxel edges.  Its centre reads the gap's darkness (about 1e-6 of the board's
  light at the pieces' bases of the OpenChessSet), which trilinear blending then spread as a dark
  halo onto the board around each piece; it is invalid (SQUEEZED) and filled from its
  neighbours.  Measured there (48 x 11 x 48, 128 directions): the 46 valid voxels darker than
  1e-3 of the mean had 0.77-1.0 of their directions within half a voxel edge, every other valid
  voxel at most 0.77 (the 99.9th percentile 0.54); in a room, a voxel a tenth of an edge from
  one wall has 0.4, from a corner's three about 0.78.

`inside_fraction` combines these into one number per probe, compared against
INVALID_BACKFACE_FRACTION (the reference system uses 0.1 for any back face; Unreal 0.3, DDGI
0.25): the fraction of back-face hits on closed prims, or of all back-face hits when those
reach ENCLOSED_FRACTION.  Double-sided geometry has no back.

Invalid probes take the mean of the valid probes among their 3x3x3 neighbours, repeated (each
pass lets values spread one voxel further) until every probe has a value or FILL_PASSES
passes are done; probes with no valid probe in reach get 0.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.numeric.neighbours import box_sum

INVALID_BACKFACE_FRACTION = 0.1
ENCLOSED_FRACTION = 0.6
BEHIND_FRONT_FRACTION = 0.05  # at most this many directions on front faces: behind the cards
BEHIND = -1.0  # inside_fraction of a probe behind the cards (not inside: traced, see invalid_after)
SQUEEZE_DISTANCE = 0.5  # voxel edges: hits nearer than this count toward SQUEEZED_FRACTION
SQUEEZED_FRACTION = 0.75  # directions hitting within SQUEEZE_DISTANCE past which a probe is in a gap
SQUEEZED = 1.0  # inside_fraction of a probe in a gap narrower than its voxel (invalid, not traced)
FILL_PASSES = 8


def invalid_mask(backface_fraction: np.ndarray) -> np.ndarray:
    """(N,) bool from the per-probe inside fraction (see inside_fraction)."""
    return backface_fraction >= INVALID_BACKFACE_FRACTION


def inside_fraction(
    closed_back: np.ndarray, open_back: np.ndarray, front: np.ndarray, near: np.ndarray | None = None
) -> np.ndarray:
    """Per probe: the fraction of directions whose first hit is a back face of a closed prim,
    or of any single-sided prim where back faces cover at least ENCLOSED_FRACTION or where the
    probe sees almost no front face (front, the fraction of directions that first hit a front
    face or double-sided geometry, at most BEHIND_FRONT_FRACTION, with some back face: it is
    behind the scene's cards, seeing their backs and the empty world through the gaps), for
    which the value is BEHIND: traced like a valid probe, then invalid if nothing reached it
    (invalid_after).  near: the fraction of directions hitting within SQUEEZE_DISTANCE voxel
    edges (None: not measured); from SQUEEZED_FRACTION on the probe is SQUEEZED into a gap."""
    every = closed_back + open_back
    behind = (front <= BEHIND_FRONT_FRACTION) & (every > 0)  # backs, and the rest escapes
    inside = np.where(every >= ENCLOSED_FRACTION, every, closed_back)
    out = np.where(behind & (inside < INVALID_BACKFACE_FRACTION), BEHIND, inside)
    return out if near is None else np.where(np.asarray(near) >= SQUEEZED_FRACTION, SQUEEZED, out)


def invalid_after(fraction: np.ndarray, L0: np.ndarray) -> np.ndarray:
    """(N,) bool: the probes invalid once traced: inside geometry (invalid_mask), or behind the
    scene's cards (fraction BEHIND) with nothing reaching them (L0 (N, 3) exactly 0): their 0
    is the backs of cards, which a renderer does not show, so they are filled from the scene's
    side; a probe behind cards that light does reach keeps its value."""
    return invalid_mask(fraction) | ((fraction == BEHIND) & np.all(np.asarray(L0) == 0, axis=1))


def closed_triangles(vertices: np.ndarray, triangles: np.ndarray, prim_of: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangle's prim is closed and consistently oriented (edge-manifold after
    welding vertices of the prim at bit-equal positions)."""
    if len(triangles) == 0:
        return np.zeros(0, bool)
    prim_of = np.asarray(prim_of, np.int64)
    owner = np.full(len(vertices), -1, np.int64)
    owner[triangles.ravel()] = np.repeat(prim_of, 3)
    # weld: one id per (prim, position)
    order = np.lexsort((vertices[:, 2], vertices[:, 1], vertices[:, 0], owner))
    sv, so = vertices[order], owner[order]
    new = np.ones(len(order), bool)
    new[1:] = np.any(sv[1:] != sv[:-1], axis=1) | (so[1:] != so[:-1])
    weld = np.empty(len(order), np.int64)
    weld[order] = np.cumsum(new) - 1
    w = weld[triangles]
    a, b = w.ravel(), w[:, [1, 2, 0]].ravel()
    count = int(weld.max()) + 1
    key, rev = a * count + b, b * count + a
    ks = np.sort(key)
    repeated = ks[1:][ks[1:] == ks[:-1]]  # a directed edge used twice
    pos = np.minimum(np.searchsorted(ks, rev), len(ks) - 1)
    unmatched = (ks[pos] != rev) | (a == b)  # no opposite edge: a border
    edge_prim = np.repeat(prim_of, 3)
    open_prim = np.zeros(int(prim_of.max()) + 1, bool)
    open_prim[edge_prim[unmatched]] = True
    if len(repeated):
        prim_of_weld = np.empty(count, np.int64)
        prim_of_weld[weld] = owner
        open_prim[prim_of_weld[repeated // count]] = True
    return ~open_prim[prim_of]


def fill_invalid(values: np.ndarray, valid: np.ndarray, resolution: tuple[int, int, int]) -> np.ndarray:
    """values: (N, C) in flat voxel order (x fastest); valid: (N,) bool.  Returns filled values."""
    out = values.astype(np.float64).copy()
    ok = valid.copy()
    out[~ok] = 0.0
    for _ in range(FILL_PASSES):
        if ok.all():
            break
        total = box_sum(np.concatenate([out * ok[:, None], ok[:, None].astype(np.float64)], axis=1), resolution)
        fill = ~ok & (total[:, -1] > 0)
        out[fill] = total[fill, :-1] / total[fill, -1:]
        ok = ok | fill
    return out
