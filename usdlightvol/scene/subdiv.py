"""Subdivision surfaces refined towards their limit: Catmull-Clark (any polygons) and Loop
(triangles; other polygons fan-triangulated first), vectorised numpy, a few levels.

Rules (as OpenSubdiv's defaults for USD, interpolateBoundary = edgeAndCorner): boundary edges
and edges of sharpness >= 1 use the crease (midpoint) rule, fractional sharpness blends the
smooth and sharp results, and sharpness drops by 1 per level (>= 10 is infinitely sharp).  A
vertex with two sharp edges follows the crease rule, with more than two (or an authored
corner, or a boundary vertex of a single face) it stays put.  After the last level every vertex
is moved to its limit position (Catmull-Clark: (n^2 v + 4 sum e + sum f) / (n (n + 5)); Loop:
Loop's limit mask; creases (a + 4 v + b) / 6), so vertex positions are exact on the limit
surface and only the flat facets between them approximate it.

Face-varying values (texture coordinates; `fv` of a Cage, one row per face-vertex) follow
USD's faceVaryingLinearInterpolation (FV_RULES).  "all": linear within each control face (a new
vertex takes its own old corner's value, an edge point the mean of the edge's two corners in
that face, a face point the mean of the face's corners).  The other rules refine the values as
a surface of their own, as OpenSubdiv does: face-vertices are welded where they share both the
vertex and the value, so a seam (one vertex, two values) is a boundary of that surface; it is
refined with the same scheme and the mesh's creases, its boundaries by the crease rule, and
moved to its limit.  Then "cornersOnly" and "none" keep only its corners (a face-vertex whose
value no neighbouring face shares) fixed; "cornersPlus1" (USD's fallback) also fixes the values
where three or more regions of values meet at one vertex; "cornersPlus2" is read as
"cornersPlus1" (its extra rule for darts is not applied); "boundaries" fixes every value on a
seam or the mesh's boundary, so textures are linear along them.  A single textured quad thus
reads bilinearly under every rule; a subdivided cube with one seam smooths within each region.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

INFINITE = 10.0
FV_RULES = ("none", "cornersOnly", "cornersPlus1", "cornersPlus2", "boundaries", "all")


@dataclass
class Cage:
    points: np.ndarray  # (V, 3) float64
    counts: np.ndarray  # (F,) vertices per face
    indices: np.ndarray  # (sum counts,) vertex indices
    parent: np.ndarray  # (F,) face of the original mesh each face comes from
    edge_keys: np.ndarray  # (S,) int64 sorted keys a * V + b (a < b) of sharp edges
    edge_sharp: np.ndarray  # (S,) their sharpness
    corner_sharp: np.ndarray  # (V,) vertex sharpness (0 smooth)
    fv: np.ndarray | None = None  # (sum counts, C) face-varying values, in face-vertex order


def _sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) sums of values (M, 3) by index (M,): np.add.at, but by bincount (much faster)."""
    return np.stack([np.bincount(index, values[:, c], n) for c in range(3)], axis=1)


def _key(a: np.ndarray, b: np.ndarray, nv: int) -> np.ndarray:
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return lo.astype(np.int64) * nv + hi


def _child_sharpness(
    c: Cage, es: np.ndarray, ea: np.ndarray, eb: np.ndarray, nv: int, nnv: int, n_new: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """After one refinement step: the sorted edge keys and sharpness of the child sharp edges
    ((a, e) and (e, b) of each parent edge sharper than 1, one less sharp; infinite stays
    infinite), and the corner sharpness of the new points (old vertices one less, the n_new
    edge and face points 0)."""
    keep = es > 1.0
    child_s = np.where(es[keep] >= INFINITE, INFINITE, es[keep] - 1.0)
    eids = np.nonzero(keep)[0]
    keys = np.concatenate([_key(ea[keep], nv + eids, nnv), _key(nv + eids, eb[keep], nnv)])
    vals = np.concatenate([child_s, child_s])
    order = np.argsort(keys)
    corner = np.concatenate(
        [np.where(c.corner_sharp >= INFINITE, INFINITE, np.maximum(c.corner_sharp - 1, 0)), np.zeros(n_new)]
    )
    return keys[order], vals[order], corner


def creases(indices, lengths, sharpnesses, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """USD creaseIndices/creaseLengths/creaseSharpnesses -> (sorted edge keys, sharpness)."""
    indices = np.asarray(indices, np.int64)
    lengths = np.asarray(lengths, np.int64)
    sharp = np.asarray(sharpnesses, np.float64)
    if len(lengths) == 0 or lengths.sum() != len(indices) or np.any(lengths < 2):
        return np.zeros(0, np.int64), np.zeros(0)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    nedges = lengths - 1
    chain = np.repeat(np.arange(len(lengths)), nedges)
    k = np.arange(nedges.sum()) - np.repeat(np.cumsum(nedges) - nedges, nedges)
    a = indices[starts[chain] + k]
    b = indices[starts[chain] + k + 1]
    per_edge = sharp if len(sharp) == len(a) else (sharp[chain] if len(sharp) == len(lengths) else np.zeros(len(a)))
    ok = (a >= 0) & (a < nv) & (b >= 0) & (b < nv) & (a != b)
    keys = _key(a[ok], b[ok], nv)
    order = np.argsort(keys)
    keys, vals = keys[order], per_edge[ok][order]
    uniq, first = np.unique(keys, return_index=True)
    return uniq, np.maximum.reduceat(vals, first) if len(vals) else vals


def _topology(counts: np.ndarray, indices: np.ndarray, nv: int):
    """Per face-vertex: face, next vertex; unique edges with their faces count."""
    nf = len(counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    face = np.repeat(np.arange(nf), counts)
    k = np.arange(len(indices)) - starts[face]
    nxt = indices[starts[face] + (k + 1) % counts[face]]
    prv = indices[starts[face] + (k - 1) % counts[face]]
    keys = _key(indices, nxt, nv)
    ukeys, fv_edge, nfaces = np.unique(keys, return_inverse=True, return_counts=True)
    return face, nxt, prv, ukeys, fv_edge.reshape(-1), nfaces


def _edge_sharpness(ukeys, cage: Cage, nfaces) -> np.ndarray:
    s = np.zeros(len(ukeys))
    if len(cage.edge_keys):
        pos = np.clip(np.searchsorted(cage.edge_keys, ukeys), 0, len(cage.edge_keys) - 1)
        hit = cage.edge_keys[pos] == ukeys
        s[hit] = cage.edge_sharp[pos[hit]]
    s[nfaces != 2] = INFINITE  # boundary (and non-manifold) edges are creases
    return s


def _crease_sum(points, ea, eb, es, nv):
    """Sum of the other endpoints over each vertex's sharp edges (used when it has exactly two)."""
    s = es > 0
    out = _sum(ea[s], points[eb[s]], nv) + _sum(eb[s], points[ea[s]], nv)
    return out


def _mix(smooth, sharp, weight):
    w = np.clip(weight, 0.0, 1.0)[:, None]
    return smooth * (1 - w) + sharp * w


def catmull_clark_step(c: Cage) -> Cage:
    P, nv = c.points, len(c.points)
    counts, indices = c.counts.astype(np.int64), c.indices.astype(np.int64)
    face, nxt, prv, ukeys, fv_edge, nfaces = _topology(counts, indices, nv)
    nf, ne = len(counts), len(ukeys)
    ea, eb = ukeys // nv, ukeys % nv
    es = _edge_sharpness(ukeys, c, nfaces)
    fpt = _sum(face, P[indices], nf)
    fpt /= counts[:, None]
    # edge points
    fsum = _sum(fv_edge, fpt[face], ne)
    mid = 0.5 * (P[ea] + P[eb])
    smooth_e = np.where((nfaces == 2)[:, None], (P[ea] + P[eb] + fsum) / 4.0, mid)
    ept = _mix(smooth_e, mid, es)
    # vertex points
    valence = np.bincount(ea, minlength=nv) + np.bincount(eb, minlength=nv)
    nfv = np.bincount(indices, minlength=nv)
    favg = _sum(indices, fpt[face], nv)
    favg /= np.maximum(nfv, 1)[:, None]
    ravg = _sum(ea, mid, nv) + _sum(eb, mid, nv)
    ravg /= np.maximum(valence, 1)[:, None]
    n = np.maximum(valence, 1)[:, None].astype(np.float64)
    smooth_v = (favg + 2 * ravg + (n - 3) * P) / n
    vpt = _vertex_points(P, smooth_v, ea, eb, es, c.corner_sharp, nfv)
    # new topology: one quad per face-vertex (v_k, e_k, f, e_{k-1})
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = np.arange(len(indices)) - starts[face]
    prev_fv = starts[face] + (k - 1) % counts[face]
    quads = np.stack([indices, nv + fv_edge, nv + ne + face, nv + fv_edge[prev_fv]], axis=1)
    new_pts = np.concatenate([vpt, ept, fpt])
    nnv = len(new_pts)
    keys, vals, corner = _child_sharpness(c, es, ea, eb, nv, nnv, ne + nf)
    fv = None
    if c.fv is not None:  # linear within the face: corner, edge midpoints, face mean
        x = np.asarray(c.fv, np.float64)
        centre = np.stack([np.bincount(face, x[:, j], nf) for j in range(x.shape[1])], axis=1) / counts[:, None]
        next_fv = starts[face] + (k + 1) % counts[face]
        fv = np.stack([x, 0.5 * (x + x[next_fv]), centre[face], 0.5 * (x + x[prev_fv])], axis=1).reshape(-1, x.shape[1])
    return Cage(new_pts, np.full(len(quads), 4), quads.reshape(-1), c.parent[face], keys, vals, corner, fv)


def _vertex_points(P, smooth_v, ea, eb, es, corner_sharp, nfv):
    """Vertex rule with creases, corners and edgeAndCorner boundaries."""
    nv = len(P)
    sharp = es > 0
    nsharp = np.bincount(ea[sharp], minlength=nv) + np.bincount(eb[sharp], minlength=nv)
    ssum = np.bincount(ea[sharp], np.minimum(es[sharp], 1.0), nv) + np.bincount(
        eb[sharp], np.minimum(es[sharp], 1.0), nv
    )
    crease_nb = _crease_sum(P, ea, eb, es, nv)
    crease_v = (crease_nb + 6 * P) / 8
    out = smooth_v.copy()
    two = nsharp == 2
    out[two] = _mix(smooth_v[two], crease_v[two], ssum[two] / 2)
    fixed = (nsharp > 2) | (corner_sharp > 0) | ((nfv == 1) & (nsharp >= 2))
    w = np.where(nsharp > 2, 1.0, np.minimum(np.maximum(corner_sharp, (nfv == 1) * 1.0), 1.0))
    out[fixed] = _mix(out[fixed], P[fixed], w[fixed])
    return out


def loop_step(c: Cage) -> Cage:
    P, nv = c.points, len(c.points)
    tri = c.indices.reshape(-1, 3).astype(np.int64)
    counts = np.full(len(tri), 3)
    face, nxt, prv, ukeys, fv_edge, nfaces = _topology(counts, tri.reshape(-1), nv)
    ne = len(ukeys)
    ea, eb = ukeys // nv, ukeys % nv
    es = _edge_sharpness(ukeys, c, nfaces)
    opp = _sum(fv_edge, P[prv], ne)  # the vertex opposite each face-edge
    mid = 0.5 * (P[ea] + P[eb])
    smooth_e = np.where((nfaces == 2)[:, None], 0.375 * (P[ea] + P[eb]) + 0.125 * opp, mid)
    ept = _mix(smooth_e, mid, es)
    valence = np.bincount(ea, minlength=nv) + np.bincount(eb, minlength=nv)
    nb = _sum(ea, P[eb], nv) + _sum(eb, P[ea], nv)
    n = np.maximum(valence, 1).astype(np.float64)
    beta = (0.625 - (0.375 + 0.25 * np.cos(2 * np.pi / n)) ** 2) / n
    smooth_v = (1 - n * beta)[:, None] * P + beta[:, None] * nb
    vpt = _vertex_points(P, smooth_v, ea, eb, es, c.corner_sharp, np.bincount(tri.reshape(-1), minlength=nv))
    e = (nv + fv_edge).reshape(-1, 3)  # e[:, k] is the edge (v_k, v_{k+1})
    t0 = np.stack([tri[:, 0], e[:, 0], e[:, 2]], axis=1)
    t1 = np.stack([tri[:, 1], e[:, 1], e[:, 0]], axis=1)
    t2 = np.stack([tri[:, 2], e[:, 2], e[:, 1]], axis=1)
    t3 = e
    new_tri = np.stack([t0, t1, t2, t3], axis=1).reshape(-1, 3)
    new_pts = np.concatenate([vpt, ept])
    nnv = len(new_pts)
    keys, vals, corner = _child_sharpness(c, es, ea, eb, nv, nnv, ne)
    fv = None
    if c.fv is not None:  # linear within the triangle: corners and edge midpoints, as new_tri
        x = np.asarray(c.fv, np.float64).reshape(len(tri), 3, -1)
        m = 0.5 * (x + x[:, [1, 2, 0]])  # m[:, k]: the midpoint of edge (v_k, v_k+1), as e[:, k]
        fv = np.stack(
            [
                np.stack([x[:, 0], m[:, 0], m[:, 2]], axis=1),
                np.stack([x[:, 1], m[:, 1], m[:, 0]], axis=1),
                np.stack([x[:, 2], m[:, 2], m[:, 1]], axis=1),
                m,
            ],
            axis=1,
        ).reshape(-1, x.shape[2])
    return Cage(new_pts, np.full(len(new_tri), 3), new_tri.reshape(-1), np.repeat(c.parent, 4), keys, vals, corner, fv)


def limit_positions(c: Cage, scheme: str) -> np.ndarray:
    """(V, 3) limit positions of the vertices of a refined cage (all quads for catmullClark,
    all triangles for loop)."""
    P, nv = c.points, len(c.points)
    counts, indices = c.counts.astype(np.int64), c.indices.astype(np.int64)
    face, nxt, prv, ukeys, fv_edge, nfaces = _topology(counts, indices, nv)
    ea, eb = ukeys // nv, ukeys % nv
    es = _edge_sharpness(ukeys, c, nfaces)
    valence = np.bincount(ea, minlength=nv) + np.bincount(eb, minlength=nv)
    nb = _sum(ea, P[eb], nv) + _sum(eb, P[ea], nv)
    n = np.maximum(valence, 1).astype(np.float64)
    if scheme == "loop":
        beta = (0.625 - (0.375 + 0.25 * np.cos(2 * np.pi / n)) ** 2) / n
        chi = 1.0 / (0.375 / beta + n)
        smooth = (1 - n * chi)[:, None] * P + chi[:, None] * nb
    else:
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        k = np.arange(len(indices)) - starts[face]
        diag = indices[starts[face] + (k + 2) % counts[face]]
        dsum = _sum(indices, P[diag], nv)
        smooth = (n[:, None] ** 2 * P + 4 * nb + dsum) / (n * (n + 5))[:, None]
    sharp = es > 0
    nsharp = np.bincount(ea[sharp], minlength=nv) + np.bincount(eb[sharp], minlength=nv)
    nfv = np.bincount(indices, minlength=nv)
    out = smooth
    two = nsharp == 2
    crease = (_crease_sum(P, ea, eb, es, nv) + 4 * P) / 6
    out[two] = crease[two]
    fixed = (nsharp > 2) | (c.corner_sharp > 0) | ((nfv == 1) & (nsharp >= 2))
    out[fixed] = P[fixed]
    return out


def refine(
    points,
    counts,
    indices,
    scheme: str,
    level: int,
    crease_keys=None,
    crease_sharp=None,
    corner_indices=None,
    corner_sharp=None,
    to_limit: bool = True,
    fv=None,
    fv_rule: str = "all",
) -> Cage:
    """Refine a cage `level` times (level >= 1) and, by default, move the vertices to the limit.
    fv: (sum counts, C <= 3) face-varying values to carry along (the result's `fv`), by the
    faceVaryingLinearInterpolation `fv_rule` (FV_RULES; module notes)."""
    if fv_rule not in FV_RULES:
        raise ValueError(f"faceVaryingLinearInterpolation {fv_rule!r} is not one of {', '.join(FV_RULES)}")
    points = np.asarray(points, np.float64)
    counts = np.asarray(counts, np.int64)
    indices = np.asarray(indices, np.int64)
    nv = len(points)
    corner = np.zeros(nv)
    if corner_indices is not None and len(corner_indices):
        ci = np.asarray(corner_indices, np.int64)
        cs = np.asarray(corner_sharp, np.float64)
        cs = cs if len(cs) == len(ci) else np.full(len(ci), cs[0] if len(cs) else 0.0)
        ok = (ci >= 0) & (ci < nv)
        corner[ci[ok]] = np.maximum(corner[ci[ok]], cs[ok])
    parent = np.arange(len(counts))
    if scheme == "loop" and np.any(counts != 3):
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        ntri = np.maximum(counts - 2, 0)
        f = np.repeat(np.arange(len(counts)), ntri)
        k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
        s = starts[f]
        fan = np.stack([s, s + k + 1, s + k + 2], axis=1).reshape(-1)
        indices = indices[fan]
        counts, parent = np.full(len(f), 3), f
        fv = None if fv is None else np.asarray(fv)[fan]
    keys = np.zeros(0, np.int64) if crease_keys is None else np.asarray(crease_keys, np.int64)
    vals = np.zeros(0) if crease_sharp is None else np.asarray(crease_sharp, np.float64)
    linear = fv is not None and fv_rule == "all"
    cage = Cage(points, counts, indices, parent, keys, vals, corner, np.asarray(fv, np.float64) if linear else None)
    values = None if fv is None or linear else fv_cage(cage, np.asarray(fv, np.float64), fv_rule)
    step = loop_step if scheme == "loop" else catmull_clark_step
    for _ in range(max(int(level), 1)):
        cage = step(cage)
        values = None if values is None else step(values)
    if to_limit:
        cage.points = limit_positions(cage, scheme)
    if values is not None:  # the same faces in the same order: read each face-vertex's value
        at = limit_positions(values, scheme) if to_limit else values.points
        cage.fv = at[values.indices][:, : np.asarray(fv).shape[1]]
    return cage


def fv_cage(cage: Cage, fv: np.ndarray, rule: str) -> Cage:
    """The face-varying values of `cage` (fv: (sum counts, C <= 3)) as a cage of their own:
    face-vertices welded where vertex and value agree (a seam is then a boundary), the mesh's
    creases on the edges between welded values, and the rule's fixed values as corners."""
    c = fv.shape[1]
    if c > 3:
        raise ValueError(f"face-varying values of {c} components: at most 3 are refined")
    welded, idx = np.unique(np.column_stack([cage.indices.astype(np.float64), fv]), axis=0, return_inverse=True)
    idx = idx.reshape(-1).astype(np.int64)
    vert = welded[:, 0].astype(np.int64)  # the mesh vertex of each welded value
    pts = np.zeros((len(welded), 3))
    pts[:, :c] = welded[:, 1:]
    nu = len(welded)
    corner = cage.corner_sharp[vert].copy()
    if rule in ("cornersPlus1", "cornersPlus2"):  # three or more regions of values meet here
        regions = np.bincount(vert, minlength=len(cage.points))
        corner[regions[vert] >= 3] = INFINITE
    # the mesh's sharp edges, on the edges between welded values
    counts = cage.counts.astype(np.int64)
    face, nxt, _, ukeys, fv_edge, nfaces = _topology(counts, idx, nu)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    k = np.arange(len(idx)) - starts[face]
    nxt_v = cage.indices[starts[face] + (k + 1) % counts[face]]
    vkeys = _key(cage.indices.astype(np.int64), nxt_v.astype(np.int64), len(cage.points))
    sharp = np.zeros(len(idx))
    if len(cage.edge_keys):
        pos = np.clip(np.searchsorted(cage.edge_keys, vkeys), 0, len(cage.edge_keys) - 1)
        hit = cage.edge_keys[pos] == vkeys
        sharp[hit] = cage.edge_sharp[pos[hit]]
    es = np.zeros(len(ukeys))
    np.maximum.at(es, fv_edge, sharp)
    if rule == "boundaries":  # every value on a boundary of the values stays put
        ea, eb = ukeys // nu, ukeys % nu
        edge = nfaces != 2
        corner[ea[edge]] = INFINITE
        corner[eb[edge]] = INFINITE
    keep = es > 0
    return Cage(pts, counts, idx, cage.parent, ukeys[keep], es[keep], corner)


def auto_level(
    points: np.ndarray,
    counts: np.ndarray,
    indices: np.ndarray,
    target_edge: float,
    max_faces: float,
    max_level: int = 4,
) -> int:
    """The smallest level (0..max_level) whose edges are at most target_edge (the longest cage
    edge halves per level; 0: the cage is already that fine), lowered while the face count
    would exceed max_faces (np.inf: no budget)."""
    counts = np.asarray(counts, np.int64)
    indices = np.asarray(indices, np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    face = np.repeat(np.arange(len(counts)), counts)
    k = np.arange(len(indices)) - starts[face]
    nxt = indices[starts[face] + (k + 1) % counts[face]]
    longest = float(np.linalg.norm(points[indices] - points[nxt], axis=1).max()) if len(indices) else 0.0
    if not (target_edge > 0 and longest > target_edge):
        return 0
    level = int(np.clip(np.ceil(np.log2(longest / target_edge)), 1, max_level))
    base = float(counts.sum())  # faces after level 1
    while level > 0 and base * 4 ** (level - 1) > max_faces:
        level -= 1
    return level
