"""The numpy oracle of the compiled kernels (usdlightvol/numeric/kernels.py).

The package has one numeric path, the kernels.  These are the numpy versions that ran beside
them until the switch between the two went: written as whole-array expressions rather than
loops over points, so they share no code with the kernels and an error in a kernel's loop
shows up as a difference (tests/numeric/test_kernel_oracle.py).  Plain functions of arrays (or
of the light / sampler whose arrays a kernel takes), the same conventions as the kernels:
float64, unit directions, solid-angle pdfs per steradian, rectangle lights emitting along
-cross(ex, ey).  Nothing here runs in a bake.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.numeric import sampling
from usdlightvol.transport.trace import FLOAT_ERROR, offset_along

TOP = np.nextafter(1.0, 0.0)


# -- directions ----------------------------------------------------------------------------------
def cosine_hemisphere(u: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(directions, pdf cos / pi) about unit normals n (kernels.cosine_hemisphere)."""
    d = sampling.cosine_hemisphere(u, n)
    return d, np.maximum(np.einsum("ij,ij->i", d, n), 0.0) / np.pi


def lattice(u: np.ndarray, k: int, strata: int = 1) -> np.ndarray:
    """(k N, D) copies of u (N, D <= 4) (kernels.lattice, integrator._lattice): column 0 moved
    by j / k of its 1/strata cell modulo the cell, the others by j times a rank-1 lattice step."""
    g = np.array([1.0, 0.7548776662466927, 0.5698402909980532, 0.4301597090019468][: u.shape[1]])
    shifts = (np.arange(k)[:, None] * g[None, :] / k) % 1.0
    out = (u[None, :, :] + shifts[:, None, :]) % 1.0
    cell = np.floor(u[:, 0] * strata)
    within = (u[None, :, 0] * strata - cell[None, :] + np.arange(k)[:, None] / k) % 1.0
    out[:, :, 0] = np.minimum((cell[None, :] + within) / strata, TOP)
    return out.reshape(-1, u.shape[1])


# -- piecewise-constant distributions --------------------------------------------------------------
def search_rows(cdf: np.ndarray, rows: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Per number, the last bin j < n of row `rows` of cdf (V, n + 1) with cdf[row, j] <= u: a
    binary search vectorised over the numbers (zero-width bins never chosen)."""
    rows = np.asarray(rows, np.int64)
    lo = np.zeros(len(rows), np.int64)
    hi = np.full(len(rows), cdf.shape[1] - 1, np.int64)
    while np.any(hi - lo > 1):
        mid = (lo + hi) >> 1
        go = cdf[rows, mid] <= u
        lo = np.where(go, mid, lo)
        hi = np.where(go, hi, mid)
    return lo


def table_pick(cdf: np.ndarray, table: np.ndarray, order: np.ndarray, rows: np.ndarray, u: np.ndarray):
    """(light index, pmf) per point from its row of a PickTable (kernels.table_pick)."""
    rows = np.asarray(rows, np.int64)
    if not table.shape[1]:
        return np.zeros(len(rows), np.int64), np.zeros(len(rows))
    idx = order[search_rows(cdf, rows, np.clip(u, 0.0, TOP))]
    return idx, table[rows, idx]


def sample_2d(dist: sampling.Distribution2D, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distribution2D.sample (kernels.sample_2d): ((N, 2) points, (N,) density per unit area)."""
    y, _, vr = dist.marginal.sample(u[:, 1])
    ux = np.clip(u[:, 0], 0.0, TOP)
    x = search_rows(dist.cond_cdf, y, ux)
    ur = np.clip((ux - dist.cond_cdf[y, x]) / dist.cond_pmf[y, x], 0.0, TOP)
    return np.stack([(x + ur) / dist.w, (y + vr) / dist.h], axis=1), dist.density[y, x]


# -- rectangle lights ---------------------------------------------------------------------------------
def rect_frame(light) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(x, y, z = x cross y unit axes, edge lengths lx, ly) of a rect AreaLight; it emits along -z."""
    lx, ly = 2.0 * np.linalg.norm(light.ex), 2.0 * np.linalg.norm(light.ey)
    x, y = light.ex / (lx / 2), light.ey / (ly / 2)
    return x, y, np.cross(x, y), lx, ly


def rect_near(light, p: np.ndarray) -> np.ndarray:
    """(N,) receivers the spherical-rectangle sampler is for: the solid angle estimated from the
    centre is at least light.min_solid_angle (the rest sample by area)."""
    _, _, z, lx, ly = rect_frame(light)
    dc = light.centre[None, :] - p
    dc2 = np.einsum("ij,ij->i", dc, dc)
    return (dc @ z) * lx * ly > light.min_solid_angle * dc2 * np.sqrt(dc2)


def rect_setup(corner, p, x, y, z, lx, ly) -> dict:
    """Spherical-rectangle quantities (Urena et al. 2013) of the rectangle corner + [0, lx] x +
    [0, ly] y seen from p: local extents, the solid angle S and `use` (p on the emitting side and
    S large enough for the formulas' precision)."""
    d = corner[None, :] - p
    x0, y0, zc = d @ x, d @ y, d @ z
    z0 = -np.abs(zc)
    x1, y1 = x0 + lx, y0 + ly
    z2 = z0 * z0
    ry0, ry1 = np.sqrt(z2 + y0 * y0), np.sqrt(z2 + y1 * y1)
    az = np.abs(z0)  # interior angles atan2(|z0| r_i, c_i), two at a time as complex products
    s0, c0 = az * np.sqrt(z2 + x1 * x1 + y0 * y0), y0 * x1
    s1, c1 = az * np.sqrt(z2 + x1 * x1 + y1 * y1), -x1 * y1
    s2, c2 = az * np.sqrt(z2 + x0 * x0 + y1 * y1), x0 * y1
    s3, c3 = az * np.sqrt(z2 + x0 * x0 + y0 * y0), -x0 * y0
    g01 = np.arctan2(s0 * c1 + c0 * s1, c0 * c1 - s0 * s1)
    g23 = np.arctan2(s2 * c3 + c2 * s3, c2 * c3 - s2 * s3)
    g01 = np.where(g01 < 0, g01 + 2.0 * np.pi, g01)
    g23 = np.where(g23 < 0, g23 + 2.0 * np.pi, g23)
    with np.errstate(divide="ignore", invalid="ignore"):
        b0, b1 = -y0 / ry0, y1 / ry1
    k = 2.0 * np.pi - g23
    solid = g01 - k
    use = (zc > 1e-9 * max(lx, ly)) & (solid > 1e-3) & np.isfinite(solid)
    return dict(x0=x0, y0=y0, z0=z0, x1=x1, y1=y1, b0=b0, b1=b1, k=k, S=solid, use=use)


def rect_solid(light, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(solid angle, sampled uniformly in it?) per receiver of a rect light."""
    x, y, z, lx, ly = rect_frame(light)
    near = rect_near(light, p)
    solid, use = np.zeros(len(p)), np.zeros(len(p), bool)
    i = np.nonzero(near)[0]
    if len(i):
        g = rect_setup(light.centre - light.ex - light.ey, p[i], x, y, z, lx, ly)
        solid[i], use[i] = g["S"], g["use"]
    return solid, use


def rect_sample(light, p: np.ndarray, u: np.ndarray):
    """(wi, dist, value, pdf) of a rect AreaLight (kernels.rect_sample with value = radiance x
    factor): uniform in the solid angle where rect_solid says so, else AreaLight._sample_area."""
    x, y, z, lx, ly = rect_frame(light)
    area = light._sample_area(p, u)
    wi, dist, value, pdf = area.wi.copy(), area.dist.copy(), area.value.copy(), area.pdf.copy()
    i = np.nonzero(rect_near(light, p))[0]
    if not len(i):
        return wi, dist, value, pdf
    g = rect_setup(light.centre - light.ex - light.ey, p[i], x, y, z, lx, ly)
    i, g = i[g["use"]], {k: v[g["use"]] for k, v in g.items()}
    x0, y0, z0, x1, y1, b0, b1, k, s = (g[n] for n in ("x0", "y0", "z0", "x1", "y1", "b0", "b1", "k", "S"))
    au = u[i, 0] * s + k
    sin_au = np.sin(au)
    fu = (np.cos(au) * b0 - b1) / np.where(np.abs(sin_au) > 1e-12, sin_au, 1e-12)
    cu = np.clip(np.sign(fu) / np.sqrt(fu * fu + b0 * b0), -1.0, 1.0)
    xu = np.clip(-(cu * z0) / np.sqrt(np.maximum(1.0 - cu * cu, 1e-300)), x0, x1)
    dd2 = xu * xu + z0 * z0
    h0 = y0 / np.sqrt(dd2 + y0 * y0)
    h1 = y1 / np.sqrt(dd2 + y1 * y1)
    hv = h0 + u[i, 1] * (h1 - h0)
    hv2 = hv * hv
    yv = np.where(hv2 < 1.0 - 1e-12, hv * np.sqrt(dd2) / np.sqrt(np.maximum(1.0 - hv2, 1e-300)), y1)
    d = np.sqrt(xu * xu + yv * yv + z0 * z0)
    wi[i] = (np.stack([xu, yv, -z0], axis=1) / d[:, None]) @ np.stack([x, y, z])
    dist[i] = d
    value[i] = light._shape(-wi[i]) * s[:, None]
    pdf[i] = 1.0 / s
    return wi, dist, value, pdf


def rect_hit(light, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(N,) distance to the emitting side of a rect light along rays, inf on a miss (kernels.rect_hit)."""
    n = light.normal
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((light.centre - o) @ n) / denom
    t = np.where(np.isfinite(t) & (denom < 0) & (t > 0), t, np.inf)
    q = o + d * np.where(np.isfinite(t), t, 0.0)[:, None] - light.centre
    a = q @ light.ex / (light.ex @ light.ex)
    b = q @ light.ey / (light.ey @ light.ey)
    return np.where(np.maximum(np.abs(a), np.abs(b)) <= 1, t, np.inf)


def rect_pdf(light, p: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """(N,) solid-angle pdf of rect_sample toward unit wi (kernels.rect_pdf)."""
    t = rect_hit(light, p, wi)
    ok = np.isfinite(t)
    tt = np.where(ok, t, 0.0)
    cos_l = np.abs(wi @ light.normal)
    with np.errstate(divide="ignore", invalid="ignore"):
        area_pdf = np.where(ok & (cos_l > 0), tt * tt / (light.area * np.where(cos_l > 0, cos_l, 1.0)), 0.0)
        solid, use = rect_solid(light, p)
        return np.where(use, np.where(ok, 1.0 / np.where(use, solid, 1.0), 0.0), area_pdf)


# -- sphere lights ------------------------------------------------------------------------------------
def _cone(p, centre, radius):
    """(unit axis to the centre, its distance (1 inside), outside?, 1 - cos of the half-angle)."""
    d = centre - p
    dc = np.linalg.norm(d, axis=1)
    outside = dc > radius
    dc_safe = np.where(outside, dc, 1.0)
    s2 = np.minimum((radius / dc_safe) ** 2, 1.0)
    return d / dc_safe[:, None], dc_safe, outside, s2 / (1.0 + np.sqrt(1.0 - s2))


def sphere_sample(p, u, centre, radius):
    """(wi, distance to the surface, solid angle) uniform in the cone each sphere (per-point
    centre and radius) subtends from p; solid angle 0 inside (kernels.sphere_sample)."""
    axis, dc, outside, omc = _cone(p, centre, radius)
    wi = sampling.uniform_cone(u, axis, 1.0 - omc)
    b = np.einsum("ij,ij->i", wi, axis) * dc
    t = np.maximum(b - np.sqrt(np.maximum(radius**2 - (dc**2 - b * b), 0.0)), 0.0)
    return wi, np.where(outside, t, 0.0), np.where(outside, 2.0 * np.pi * omc, 0.0)


def sphere_pdf(p, wi, centre, radius):
    """(N,) 1 / solid angle where wi lies in the cone of sphere i seen from p, else 0 (kernels.sphere_pdf)."""
    axis, _, outside, omc = _cone(p, centre, radius)
    inside = np.einsum("ij,ij->i", wi, axis) >= 1.0 - omc
    solid = 2.0 * np.pi * omc
    with np.errstate(divide="ignore"):
        return np.where(outside & inside & (solid > 0), 1.0 / np.where(solid > 0, solid, 1.0), 0.0)


# -- the light BVH and the cell tables ------------------------------------------------------------------
def _children(sampler, k, p, n=None):
    """(P(left child), both children zero?) at points p of inner nodes k."""
    m = len(k)
    both = sampler._node_importance(
        np.concatenate([sampler.left[k], sampler.right[k]]),
        np.concatenate([p, p]),
        None if n is None else np.concatenate([n, n]),
    )
    ia, ib = both[:m], both[m:]
    tot = ia + ib
    return np.where(tot > 0, ia / np.where(tot > 0, tot, 1.0), 0.5), tot <= 0


def _p_tree(sampler, p, nrm=None):
    """(N,) P(the tree) against the infinite lights, and their (N, I) probabilities."""
    n = len(p)
    tree = sampler._node_importance(np.full(n, sampler.root), p, nrm) if sampler.root >= 0 else np.zeros(n)
    tot = tree + sampler.inf_weight.sum()
    with np.errstate(invalid="ignore", divide="ignore"):
        pt = np.where(tot > 0, tree / np.where(tot > 0, tot, 1.0), 0.0)
        pinf = np.where(tot[:, None] > 0, sampler.inf_weight[None, :] / np.where(tot > 0, tot, 1.0)[:, None], 0.0)
    return pt, pinf


def tree_sample(sampler, p: np.ndarray, u: np.ndarray, nrm: np.ndarray | None = None):
    """(light index, pick probability) by a LightSampler's BVH, all points walking down level by
    level together (kernels.bvh_sample): the infinite lights first in [0, 1 - P(tree))."""
    n = len(p)
    idx, pmf = np.zeros(n, np.int64), np.zeros(n)
    u = np.clip(np.asarray(u, np.float64), 0.0, TOP)
    pt, pinf = _p_tree(sampler, p, nrm)
    if len(sampler.inf_ids):
        cdf = np.cumsum(pinf, axis=1)
        j = np.minimum((u[:, None] >= cdf).sum(axis=1), len(sampler.inf_ids) - 1)
        take = u < cdf[:, -1]
        idx[take] = sampler.inf_ids[j[take]]
        pmf[take] = pinf[take, j[take]]
        base = np.where(take, 0.0, cdf[:, -1])
    else:
        take, base = np.zeros(n, bool), np.zeros(n)
    rows = np.nonzero(~take & (pt > 0))[0]
    if not len(rows) or sampler.root < 0:
        return idx, pmf
    uu = np.clip((u[rows] - base[rows]) / pt[rows], 0.0, TOP)
    prob = pt[rows].copy()
    node = np.full(len(rows), sampler.root)
    active = np.nonzero(sampler.leaf[node] < 0)[0]
    while len(active):
        k = node[active]
        pl, dead = _children(sampler, k, p[rows[active]], None if nrm is None else nrm[rows[active]])
        left = uu[active] < pl
        node[active] = np.where(left, sampler.left[k], sampler.right[k])
        q = np.where(left, pl, 1.0 - pl)
        prob[active] *= np.where(dead, 0.0, q)
        uu[active] = np.clip(
            np.where(left, uu[active] / np.where(pl > 0, pl, 1.0), (uu[active] - pl) / np.where(q > 0, q, 1.0)),
            0.0,
            TOP,
        )
        active = active[sampler.leaf[node[active]] < 0]
    idx[rows], pmf[rows] = sampler.leaf[node], prob
    return idx, pmf


def tree_pmf(sampler, p: np.ndarray, idx: np.ndarray, nrm: np.ndarray | None = None) -> np.ndarray:
    """(N,) pick probability of light idx by the BVH, walking each light's root path (kernels.bvh_pmf)."""
    out = np.zeros(len(p))
    pt, pinf = _p_tree(sampler, p, nrm)
    for j, li in enumerate(sampler.inf_ids):
        out[idx == li] = pinf[idx == li, j]
    fin = np.nonzero((sampler.leaf_node[idx] >= 0) & ~sampler.infinite[idx])[0]
    prob = pt[fin].copy()
    li = idx[fin]
    for lvl in range(sampler.path_node.shape[1]):
        k = sampler.path_node[li, lvl]
        on = np.nonzero(k >= 0)[0]
        if not len(on):
            break
        pl, dead = _children(sampler, k[on], p[fin[on]], None if nrm is None else nrm[fin[on]])
        q = np.where(sampler.path_side[li[on], lvl] == 1, 1.0 - pl, pl)
        prob[on] *= np.where(dead, 0.0, q)
    out[fin] = prob
    return out


_BIN_AXES = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0]])
_CORNERS = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])


def _cos_past(c, s, cb, sb):
    """cos(max(theta - beta, 0)) clipped at 0, from cos/sin of theta and of beta."""
    return np.where(c >= cb, 1.0, np.maximum(c * cb + s * sb, 0.0))


def cell_importance(centres, bins, cell, lc, lr, lw, ln, planar, eps, axis_share) -> np.ndarray:
    """(C, L) CellTables importance of lights (centres lc, radii lr, weights lw, planar emitters'
    normals ln) at cells (centres (C, 3), normal bins (C,)) of edge `cell` (kernels.cell_importance)."""
    half = 0.5 * np.sqrt(3.0) * cell
    d = lc[None, :, :] - centres[:, None, :]
    dist2 = np.einsum("cli,cli->cl", d, d)
    base = lw[None, :] / (dist2 + half * half + lr[None, :] ** 2)
    reach = lr[None, :] + half
    far = dist2 > reach * reach
    dist = np.sqrt(np.where(far, dist2, 1.0))
    sd = np.where(far, reach / dist, 0.0)
    cd = np.sqrt(1.0 - sd * sd)
    ct = np.clip(np.einsum("cli,ci->cl", d, _BIN_AXES[bins]) / dist, -1.0, 1.0)
    st = np.sqrt(np.maximum(1.0 - ct * ct, 0.0))
    along = _cos_past(ct, st, cd, sd)
    ca, sa = 1.0 / np.sqrt(3.0), np.sqrt(2.0 / 3.0)
    cw, sw = ca * cd - sa * sd, sa * cd + ca * sd
    cone = np.where(sw < 0, 1.0, _cos_past(ct, st, cw, sw))
    recv = np.where(far, axis_share * along + (1.0 - axis_share) * cone, 1.0)
    cp = np.clip(-np.einsum("cli,li->cl", d, ln) / dist, -1.0, 1.0)
    emit = np.where(far & planar[None, :], _cos_past(cp, np.sqrt(np.maximum(1.0 - cp * cp, 0.0)), cd, sd), 1.0)
    imp = base * np.maximum(recv * emit, eps)
    corners = centres[:, None, :] + cell * _CORNERS[None, :, :]
    side = np.einsum("cki,li->clk", corners, ln) - np.einsum("li,li->l", lc, ln)[None, :, None]
    return np.where(planar[None, :] & np.all(side <= 0, axis=2), 0.0, imp)


# -- the path loop ------------------------------------------------------------------------------------
def surface_hits(o, d, prim, t, err, normals, double_sided):
    """(keep, next origins, normals toward the ray, back) after a closest-hit batch
    (kernels.surface_hits): rays that hit a front face (or either side of a double-sided
    triangle), their hit points moved along ns by trace.offset_along; rays on one-sided back faces."""
    hit = prim >= 0
    tri = np.where(hit, prim, 0)
    ng = normals[tri]
    front = np.einsum("ij,ij->i", ng, d) < 0
    two = double_sided[tri]
    keep = np.nonzero(hit & (front | two))[0]
    back = np.nonzero(hit & ~front & ~two)[0]
    ns = np.where(front[keep][:, None], ng[keep], -ng[keep])
    x = o[keep] + d[keep] * t[keep][:, None]
    return keep, offset_along(x, ns, err[keep]), ns, back


def roulette(beta, albedo, use_rr, u):
    """(indices alive, beta x albedo / survival) (kernels.roulette): survival min(1, max channel)."""
    beta = beta * albedo
    m = beta.max(axis=1)
    alive = m > 0
    if use_rr:
        q = np.maximum(0.0, 1.0 - m)
        alive &= u >= q
        beta = beta / np.where(q < 1.0, 1.0 - q, 1.0)[:, None]
    return np.nonzero(alive)[0], beta


def nee_weights(ns, wi, value, lpdf, pick, count, hittable, allowed):
    """(indices worth a shadow ray, scale w cos / pick) (kernels.nee_weights); ns None: a probe
    (direction pdf 1/4pi, cos 1), else cosine sampling about ns; w the power heuristic where
    `hittable`, else 1."""
    if ns is None:
        cos, pdf_dir = np.ones(len(wi)), np.full(len(wi), 1.0 / (4.0 * np.pi))
    else:
        cos = np.einsum("ij,ij->i", ns, wi)
        pdf_dir = np.maximum(cos, 0.0) / np.pi
    idx = np.nonzero((cos > 0) & np.any(value > 0, axis=1) & (pick > 0) & allowed)[0]
    w = np.where(hittable[idx], sampling.power_heuristic(count * pick[idx] * lpdf[idx], pdf_dir[idx]), 1.0)
    return idx, w * cos[idx] / pick[idx]


def probe_direct_sums(val, free, wi, known, beta, rows, control, kl):
    """(direct0 (n, 3), direct1 (n, 3, 3)): per path the mean over its kl light samples of
    v = val - b free and of v x wi, b = beta[row] where the sample's light is known, plus
    beta[row] x control[row] (kernels.probe_direct_sums)."""
    n = len(rows)
    v = val - np.where(known, beta[np.tile(rows, kl)], 0.0)[:, None] * free
    base = (beta[:, None] * control)[rows]
    d0 = v.reshape(kl, n, 3).sum(axis=0) / kl + base[:, :3]
    d1 = (v[:, :, None] * wi[:, None, :]).reshape(kl, n, 3, 3).sum(axis=0) / kl + base[:, 3:].reshape(n, 3, 3)
    return d0, d1


def replicate_means(c0, w0, direct0, direct1, v, k, m) -> np.ndarray:
    """(V, K, 12) replicate means of L0 = c0 + direct0 / 4pi and L1 = 2 c0 w0 + direct1 / 2pi
    over paths ordered probe, replicate, sample (kernels.replicate_means)."""
    n = len(c0)
    est = np.empty((n, 12))
    est[:, :3] = c0 + direct0 / (4.0 * np.pi)
    est[:, 3:] = (2.0 * c0[:, :, None] * w0[:, None, :] + direct1 / (2.0 * np.pi)).reshape(n, 9)
    return est.reshape(v, k, m, 12).mean(axis=2)


def add_cached(c0, pid, beta, albedo, cell, indirect, per_replicate, replicates) -> None:
    """c0[pid] += beta albedo indirect[replicate % K, cell] where cell >= 0 (kernels add_cached)."""
    f = cell >= 0
    r = ((pid[f] // per_replicate) % replicates) % len(indirect)
    np.add.at(c0, pid[f], beta[f] * albedo[f] * indirect[r, cell[f]])


# -- ray queries -----------------------------------------------------------------------------------
def triangle_frames(vertices: np.ndarray, triangles: np.ndarray):
    """(unit normals (0 when degenerate), plane offsets n . v0, max vertex magnitude, offset term
    2 FLOAT_ERROR max(0, m - g)) per triangle (kernels.triangle_frames; see trace.py's notes)."""
    v = vertices[triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
    ok = np.all(np.isfinite(n), axis=1)
    normal = np.where(ok[:, None], n, 0.0)
    plane = np.where(ok, np.einsum("ij,ij->i", normal, v[:, 0]), 0.0)
    m = np.einsum("tik,tk->ti", np.abs(v), np.abs(normal)).max(axis=1)
    lo, hi = v.min(axis=1), v.max(axis=1)
    gap = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(np.abs(lo), np.abs(hi))).sum(axis=1)
    return normal, plane, np.abs(v).max(axis=(1, 2)), 2.0 * FLOAT_ERROR * np.maximum(m - gap, 0.0)


def closest_hits(o, d, prim_in, t_in, u_in, v_in, normal, plane, scale, tri_error):
    """(hit, prim, t, err, u, v) of one Embree batch (kernels.closest_hits): t refined on the
    triangle's float64 plane where that agrees with Embree's float32 t."""
    prim = np.asarray(prim_in).astype(np.int64)
    t32 = np.asarray(t_in).astype(np.float64)
    hit = prim >= 0
    tri = np.where(hit, prim, 0)
    nrm = normal[tri]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        tp = (plane[tri] - np.einsum("ij,ij->i", nrm, o)) / np.einsum("ij,ij->i", nrm, d)
        ok = np.abs(tp - t32) <= 1e-3 * (t32 + scale[tri]) + 1e-12
    t = np.where(hit, np.where(ok, tp, t32), np.inf)
    zero = np.zeros(len(prim))
    uu, vv = np.asarray(u_in, np.float64), np.asarray(v_in, np.float64)
    return hit, prim, t, np.where(hit, tri_error[tri], 0.0), np.where(hit, uu, zero), np.where(hit, vv, zero)


def shadow_lengths(o, tmax, far):
    """(float32 lengths, positive?) of shadow rays: tmax less 2 FLOAT_ERROR (2 |o|_1 + 3 tmax),
    `far` where tmax is infinite (kernels.shadow_lengths)."""
    finite = np.isfinite(tmax)
    tm = np.where(finite, tmax, 0.0)
    norm1 = np.abs(o[:, 0]) + np.abs(o[:, 1]) + np.abs(o[:, 2])
    short = np.where(finite, tm - 2.0 * FLOAT_ERROR * (2.0 * norm1 + 3.0 * tm), far)
    return np.maximum(short, 0.0).astype(np.float32), short > 0
