"""Compiled inner loops (numba, `@njit(nogil=True, cache=True)`) for the integrator's hot steps.

Each kernel is a loop over points that computes, in one pass with the GIL released (so the
integrator's threads run their kernels on both cores while others wait on Embree), what a chain
of numpy calls would.  They are the one production path: the BVH walk, the surface hit, light
sampling and the path loop run nowhere else.  Independent numpy versions of them live in the
tests (tests/support/numpy_oracle.py) as the oracle tests/numeric/test_kernel_oracle.py checks
them against.  Without numba (or with a numba that does not fit this numpy, or cannot compile
here: one trivial kernel is built at import) importing this module raises KernelsUnavailable,
saying what to install.

Conventions are the callers': float64 everywhere, unit directions, solid-angle pdfs per
steradian, rectangle lights emitting along -cross(ex, ey) (lights.AreaLight).
"""

from __future__ import annotations

import math

import numpy as np

from usdlightvol.errors import BakeError


class KernelsUnavailable(BakeError, ImportError):
    """numba cannot be imported or cannot compile here: usdlightvol has no other numeric path."""


try:
    import numba
except Exception as e:  # ImportError, or a numba built for another numpy  # pragma: no cover
    raise KernelsUnavailable(
        f"usdlightvol needs numba for its compiled kernels, and importing it failed ({type(e).__name__}: {e}); "
        f"install it with ./dev setup, or pip install 'numba>=0.60' built for numpy {np.__version__}"
    ) from e

_njit = numba.njit(nogil=True, cache=True)


@_njit
def _probe(x):
    """A kernel compiled (or loaded from numba's cache) at import: the compiler works here."""
    return x + 1.0


try:
    _probe(1.0)
except Exception as e:  # an llvmlite / LLVM that cannot build code for this machine  # pragma: no cover
    raise KernelsUnavailable(
        f"usdlightvol's compiled kernels cannot be built here: numba {numba.__version__} failed to compile "
        f"({type(e).__name__}: {e}); reinstall numba and llvmlite with ./dev setup or pip install --force-reinstall numba"
    ) from e


# -- small helpers (inlined by numba) -------------------------------------------------------
@_njit
def _basis(nx, ny, nz):
    """Duff et al. 2017 tangents (tx, ty, tz, bx, by, bz), as sampling.orthonormal_basis."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return (1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny)


@_njit
def _sign(x):
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


# -- direction sampling -----------------------------------------------------------------------
@_njit
def uniform_sphere(u):
    """(N, 3) uniform directions from u (N, >=2) (sampling.uniform_sphere)."""
    n = u.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        z = 1.0 - 2.0 * u[i, 0]
        r = math.sqrt(max(0.0, 1.0 - z * z))
        phi = 2.0 * math.pi * u[i, 1]
        out[i, 0] = r * math.cos(phi)
        out[i, 1] = r * math.sin(phi)
        out[i, 2] = z
    return out


@_njit
def cosine_hemisphere(u, nrm):
    """((N, 3) cosine-distributed directions about unit normals, (N,) pdf cos/pi), as
    sampling.cosine_hemisphere (concentric disk) and the integrator's pdf."""
    n = u.shape[0]
    out = np.empty((n, 3))
    pdf = np.empty(n)
    for i in range(n):
        a = 2.0 * u[i, 0] - 1.0
        b = 2.0 * u[i, 1] - 1.0
        if a == 0.0 and b == 0.0:
            r, th = a, 0.0
        elif abs(a) > abs(b):
            r, th = a, (math.pi / 4) * (b / a)
        else:
            r, th = b, (math.pi / 2) - (math.pi / 4) * (a / b)
        dx, dy = r * math.cos(th), r * math.sin(th)
        dz = math.sqrt(max(0.0, 1.0 - (dx * dx + dy * dy)))
        tx, ty, tz, bx, by, bz = _basis(nrm[i, 0], nrm[i, 1], nrm[i, 2])
        wx = dx * tx + dy * bx + dz * nrm[i, 0]
        wy = dx * ty + dy * by + dz * nrm[i, 1]
        wz = dx * tz + dy * bz + dz * nrm[i, 2]
        out[i, 0], out[i, 1], out[i, 2] = wx, wy, wz
        pdf[i] = max(wx * nrm[i, 0] + wy * nrm[i, 1] + wz * nrm[i, 2], 0.0) / math.pi
    return out, pdf


# -- rectangle lights (lights.AreaLight, shape "rect") ------------------------------------------
@_njit
def _rect_setup(px, py, pz, cx, cy, cz, x, y, z, lx, ly):
    """Spherical-rectangle quantities of the rectangle with corner c seen from p
    (Urena et al. 2013): x0, y0, z0, x1, y1, b0, b1, k, S, use."""
    dx, dy, dz = cx - px, cy - py, cz - pz
    x0 = dx * x[0] + dy * x[1] + dz * x[2]
    y0 = dx * y[0] + dy * y[1] + dz * y[2]
    zc = dx * z[0] + dy * z[1] + dz * z[2]
    z0 = -abs(zc)
    x1, y1 = x0 + lx, y0 + ly
    z2 = z0 * z0
    ry0, ry1 = math.sqrt(z2 + y0 * y0), math.sqrt(z2 + y1 * y1)
    # interior angles g_i = atan2(|z0| r_i, c_i) (r_i the distance to corner i; the same as
    # acos(c_i / (r_x r_y)), exact near 0 and pi), two at a time: g0 + g1 and g2 + g3 are the
    # arguments of the complex products, taken in [0, 2 pi)
    az = abs(z0)
    s0, c0 = az * math.sqrt(z2 + x1 * x1 + y0 * y0), y0 * x1
    s1, c1 = az * math.sqrt(z2 + x1 * x1 + y1 * y1), -x1 * y1
    s2, c2 = az * math.sqrt(z2 + x0 * x0 + y1 * y1), x0 * y1
    s3, c3 = az * math.sqrt(z2 + x0 * x0 + y0 * y0), -x0 * y0
    g01 = math.atan2(s0 * c1 + c0 * s1, c0 * c1 - s0 * s1)
    g23 = math.atan2(s2 * c3 + c2 * s3, c2 * c3 - s2 * s3)
    if g01 < 0:
        g01 += 2.0 * math.pi
    if g23 < 0:
        g23 += 2.0 * math.pi
    b0 = -y0 / ry0 if ry0 != 0 else math.nan
    b1 = y1 / ry1 if ry1 != 0 else math.nan
    k = 2.0 * math.pi - g23
    s = g01 - k
    use = (zc > 1e-9 * max(lx, ly)) and (s > 1e-3) and math.isfinite(s)
    return x0, y0, z0, x1, y1, b0, b1, k, s, use


@_njit
def _rect_frame(ex, ey):
    nx_, ny_ = math.sqrt(ex[0] ** 2 + ex[1] ** 2 + ex[2] ** 2), math.sqrt(ey[0] ** 2 + ey[1] ** 2 + ey[2] ** 2)
    x = ex / nx_
    y = ey / ny_
    z = np.array([x[1] * y[2] - x[2] * y[1], x[2] * y[0] - x[0] * y[2], x[0] * y[1] - x[1] * y[0]])
    c = np.array([ex[1] * ey[2] - ex[2] * ey[1], ex[2] * ey[0] - ex[0] * ey[2], ex[0] * ey[1] - ex[1] * ey[0]])
    cn = math.sqrt(c[0] ** 2 + c[1] ** 2 + c[2] ** 2)
    return x, y, z, 2.0 * nx_, 2.0 * ny_, -c / cn, 4.0 * cn


@_njit
def _near(px, py, pz, centre, z, lx, ly, min_solid):
    dx, dy, dz = centre[0] - px, centre[1] - py, centre[2] - pz
    dc2 = dx * dx + dy * dy + dz * dz
    return (dx * z[0] + dy * z[1] + dz * z[2]) * lx * ly > min_solid * dc2 * math.sqrt(dc2)


@_njit
def rect_sample(p, u, centre, ex, ey, min_solid):
    """Sample a one-sided rectangle from points p (N, 3) with u (N, >=2), as
    lights.AreaLight.sample: uniform in its solid angle where that is large enough
    (Urena et al. 2013), else uniform by area.  Returns (wi (N, 3), dist (N,), factor (N,),
    pdf (N,)): value = radiance x factor (the solid angle, or area cos / d^2)."""
    n = p.shape[0]
    wi = np.empty((n, 3))
    dist = np.empty(n)
    fac = np.empty(n)
    pdf = np.empty(n)
    x, y, z, lx, ly, nrm, area = _rect_frame(ex, ey)
    corner = centre - ex - ey
    # the set-up depends on the point alone: reused while consecutive points repeat (the
    # samples of one probe), so the numbers are those of a fresh set-up
    lpx = lpy = lpz = math.nan
    near = use = False
    x0 = y0 = z0 = x1 = y1 = b0 = b1 = k = s = 0.0
    for i in range(n):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        done = False
        if not (px == lpx and py == lpy and pz == lpz):
            lpx, lpy, lpz = px, py, pz
            near = _near(px, py, pz, centre, z, lx, ly, min_solid)
            use = False
            if near:
                x0, y0, z0, x1, y1, b0, b1, k, s, use = _rect_setup(
                    px, py, pz, corner[0], corner[1], corner[2], x, y, z, lx, ly
                )
        if near:
            if use:
                au = u[i, 0] * s + k
                sin_au = math.sin(au)
                fu = (math.cos(au) * b0 - b1) / (sin_au if abs(sin_au) > 1e-12 else 1e-12)
                cu = min(1.0, max(-1.0, _sign(fu) / math.sqrt(fu * fu + b0 * b0)))
                xu = min(x1, max(x0, -(cu * z0) / math.sqrt(max(1.0 - cu * cu, 1e-300))))
                dd2 = xu * xu + z0 * z0
                h0 = y0 / math.sqrt(dd2 + y0 * y0)
                h1 = y1 / math.sqrt(dd2 + y1 * y1)
                hv = h0 + u[i, 1] * (h1 - h0)
                hv2 = hv * hv
                yv = hv * math.sqrt(dd2) / math.sqrt(max(1.0 - hv2, 1e-300)) if hv2 < 1.0 - 1e-12 else y1
                zz = -z0
                d = math.sqrt(xu * xu + yv * yv + z0 * z0)
                for c in range(3):
                    wi[i, c] = (xu * x[c] + yv * y[c] + zz * z[c]) / d
                dist[i] = d
                fac[i] = s
                pdf[i] = 1.0 / s
                done = True
        if not done:  # uniform by area (_sample_area)
            a, b = 2.0 * u[i, 0] - 1.0, 2.0 * u[i, 1] - 1.0
            qx = centre[0] + a * ex[0] + b * ey[0] - px
            qy = centre[1] + a * ex[1] + b * ey[1] - py
            qz = centre[2] + a * ex[2] + b * ey[2] - pz
            d = math.sqrt(qx * qx + qy * qy + qz * qz)
            ds = max(d, 1e-12)
            wx, wy, wz = qx / ds, qy / ds, qz / ds
            cos_l = -(wx * nrm[0] + wy * nrm[1] + wz * nrm[2])
            g = area * cos_l / (ds * ds) if cos_l > 0 else 0.0
            wi[i, 0], wi[i, 1], wi[i, 2] = wx, wy, wz
            dist[i] = d
            fac[i] = g
            pdf[i] = 1.0 / g if g > 0 else 0.0
    return wi, dist, fac, pdf


@_njit
def rect_pdf(p, w, centre, ex, ey, min_solid):
    """(N,) solid-angle pdf of rect_sample from p toward unit w (lights.AreaLight.pdf, rect)."""
    n = p.shape[0]
    out = np.zeros(n)
    x, y, z, lx, ly, nrm, area = _rect_frame(ex, ey)
    corner = centre - ex - ey
    sx = ex[0] ** 2 + ex[1] ** 2 + ex[2] ** 2
    sy = ey[0] ** 2 + ey[1] ** 2 + ey[2] ** 2
    for i in range(n):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        denom = w[i, 0] * nrm[0] + w[i, 1] * nrm[1] + w[i, 2] * nrm[2]
        ok = False
        t = 0.0
        if denom < 0:
            t = ((centre[0] - px) * nrm[0] + (centre[1] - py) * nrm[1] + (centre[2] - pz) * nrm[2]) / denom
            if t > 0 and math.isfinite(t):
                qx = px + w[i, 0] * t - centre[0]
                qy = py + w[i, 1] * t - centre[1]
                qz = pz + w[i, 2] * t - centre[2]
                a = (qx * ex[0] + qy * ex[1] + qz * ex[2]) / sx
                b = (qx * ey[0] + qy * ey[1] + qz * ey[2]) / sy
                ok = max(abs(a), abs(b)) <= 1.0
        use = False
        s = 0.0
        if _near(px, py, pz, centre, z, lx, ly, min_solid):
            r = _rect_setup(px, py, pz, corner[0], corner[1], corner[2], x, y, z, lx, ly)
            s, use = r[8], r[9]
        if use:
            out[i] = 1.0 / s if ok else 0.0
        elif ok:
            cos_l = abs(denom)
            out[i] = t * t / (area * cos_l) if cos_l > 0 else 0.0
    return out


# -- sphere lights (lights.sphere_sample / sphere_pdf, per-point centres) ------------------------
@_njit
def sphere_sample(p, u, centre, radius):
    """(wi, distance to the surface, solid angle) uniform in the cone each sphere subtends
    from p; 0 solid angle inside (lights.sphere_sample)."""
    n = p.shape[0]
    wi = np.empty((n, 3))
    dist = np.empty(n)
    solid = np.empty(n)
    for i in range(n):
        ax, ay, az = centre[i, 0] - p[i, 0], centre[i, 1] - p[i, 1], centre[i, 2] - p[i, 2]
        r = radius[i]
        dc = math.sqrt(ax * ax + ay * ay + az * az)
        outside = dc > r
        dcs = dc if outside else 1.0
        ax, ay, az = ax / dcs, ay / dcs, az / dcs
        s2 = min((r / dcs) ** 2, 1.0)
        omc = s2 / (1.0 + math.sqrt(1.0 - s2))
        cos_t = 1.0 - u[i, 0] * omc
        sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
        phi = 2.0 * math.pi * u[i, 1]
        lx, ly = sin_t * math.cos(phi), sin_t * math.sin(phi)
        tx, ty, tz, bx, by, bz = _basis(ax, ay, az)
        wx = lx * tx + ly * bx + cos_t * ax
        wy = lx * ty + ly * by + cos_t * ay
        wz = lx * tz + ly * bz + cos_t * az
        wi[i, 0], wi[i, 1], wi[i, 2] = wx, wy, wz
        b = (wx * ax + wy * ay + wz * az) * dcs
        disc = max(r * r - (dcs * dcs - b * b), 0.0)
        t = max(b - math.sqrt(disc), 0.0)
        dist[i] = t if outside else 0.0
        solid[i] = 2.0 * math.pi * omc if outside else 0.0
    return wi, dist, solid


@_njit
def sphere_pdf(p, w, centre, radius):
    """(N,) 1 / solid angle where w lies in the cone of sphere i seen from p (else 0)."""
    n = p.shape[0]
    out = np.zeros(n)
    for i in range(n):
        ax, ay, az = centre[i, 0] - p[i, 0], centre[i, 1] - p[i, 1], centre[i, 2] - p[i, 2]
        r = radius[i]
        dc = math.sqrt(ax * ax + ay * ay + az * az)
        if dc <= r:
            continue
        s2 = min((r / dc) ** 2, 1.0)
        omc = s2 / (1.0 + math.sqrt(1.0 - s2))
        if (w[i, 0] * ax + w[i, 1] * ay + w[i, 2] * az) / dc >= 1.0 - omc and omc > 0:
            out[i] = 1.0 / (2.0 * math.pi * omc)
    return out


# -- accumulation --------------------------------------------------------------------------------
@_njit
def scatter_add(acc, rows, values, scale):
    """acc[rows[i]] += values[i] * scale[i] (rows may repeat; np.add.at without its overhead)."""
    for i in range(rows.shape[0]):
        r = rows[i]
        s = scale[i]
        for c in range(acc.shape[1]):
            acc[r, c] += values[i, c] * s


# -- path vertices (transport/integrator.py, ProbeIntegrator._paths) --------------------------------------------
FLOAT_ERROR = 8.0 * 2.0**-24  # trace.FLOAT_ERROR (checked equal in tests/numeric/test_kernel_oracle.py)


@_njit
def surface_hits(o, d, prim, t, err, normals, double_sided):
    """The surface step after a closest-hit batch.  Per ray that hit the front of a triangle
    (or either side of a double-sided one): its index in `keep`, the shading normal ns (the
    geometric normal turned toward the ray's origin) and the next origin, hit point o + d t
    moved along ns by err + 2 FLOAT_ERROR |x|_1 (trace.offset_along).  `back`: rays that hit
    the back of a one-sided triangle (black)."""
    n = prim.shape[0]
    keep = np.empty(n, np.int64)
    back = np.empty(n, np.int64)
    org = np.empty((n, 3))
    ns = np.empty((n, 3))
    nk = 0
    nb = 0
    for i in range(n):
        tri = prim[i]
        if tri < 0:
            continue
        gx, gy, gz = normals[tri, 0], normals[tri, 1], normals[tri, 2]
        front = gx * d[i, 0] + gy * d[i, 1] + gz * d[i, 2] < 0
        if not front and not double_sided[tri]:
            back[nb] = i
            nb += 1
            continue
        if not front:
            gx, gy, gz = -gx, -gy, -gz
        ti = t[i]
        x0, x1, x2 = o[i, 0] + d[i, 0] * ti, o[i, 1] + d[i, 1] * ti, o[i, 2] + d[i, 2] * ti
        off = err[i] + 2.0 * FLOAT_ERROR * (abs(x0) + abs(x1) + abs(x2))
        org[nk, 0], org[nk, 1], org[nk, 2] = x0 + gx * off, x1 + gy * off, x2 + gz * off
        ns[nk, 0], ns[nk, 1], ns[nk, 2] = gx, gy, gz
        keep[nk] = i
        nk += 1
    return keep[:nk], org[:nk], ns[:nk], back[:nb]


@_njit
def roulette(beta, albedo, use_rr, u):
    """beta *= albedo, then (use_rr) Russian roulette with survival min(1, max channel),
    dividing the survivors' throughput by it.  Returns (indices alive, new beta (N, 3))."""
    n = beta.shape[0]
    out = np.empty((n, 3))
    alive = np.empty(n, np.int64)
    na = 0
    for i in range(n):
        b0, b1, b2 = beta[i, 0] * albedo[i, 0], beta[i, 1] * albedo[i, 1], beta[i, 2] * albedo[i, 2]
        m = max(b0, max(b1, b2))
        ok = m > 0
        if use_rr:
            q = max(0.0, 1.0 - m)
            ok = ok and u[i] >= q
            if q < 1.0:
                s = 1.0 - q
                b0, b1, b2 = b0 / s, b1 / s, b2 / s
        out[i, 0], out[i, 1], out[i, 2] = b0, b1, b2
        if ok:
            alive[na] = i
            na += 1
    return alive[:na], out


@_njit
def nee_weights(ns, wi, value, lpdf, pick, count, hittable, allowed):
    """Light samples worth a shadow ray and their scale w cos / pick, at probes (ns with 0
    rows: the uniform direction pdf 1/4pi, cos 1) or surfaces (cosine pdf about ns).  w is the
    power-heuristic weight of light sampling (count samples per direction sample) against the
    vertex's direction sampling, 1 for lights rays cannot hit.  Returns (indices, scale)."""
    n = wi.shape[0]
    idx = np.empty(n, np.int64)
    scale = np.empty(n)
    k = 0
    probe = ns.shape[0] == 0
    for i in range(n):
        if probe:
            cos = 1.0
            pd = 1.0 / (4.0 * math.pi)
        else:
            cos = ns[i, 0] * wi[i, 0] + ns[i, 1] * wi[i, 1] + ns[i, 2] * wi[i, 2]
            pd = max(cos, 0.0) / math.pi
        if not (cos > 0 and pick[i] > 0 and allowed[i]):
            continue
        if not (value[i, 0] > 0 or value[i, 1] > 0 or value[i, 2] > 0):
            continue
        w = 1.0
        if hittable[i]:
            pa = count * pick[i] * lpdf[i]
            if pa > 0:
                r = pd / pa  # pa = inf (delta) gives r = 0, w = 1
                w = 1.0 / (1.0 + r * r)
            else:
                w = 0.0
        idx[k] = i
        scale[k] = w * cos / pick[i]
        k += 1
    return idx[:k], scale[:k]


@_njit
def rect_hit(o, d, tmax, centre, ex, ey):
    """(N,) distance to the emitting (front) side of a rectangle along rays, inf on a miss, at
    or beyond tmax, or from behind (lights.AreaLight.hit, rect)."""
    n = o.shape[0]
    out = np.full(n, np.inf)
    x, y, z, lx, ly, nrm, area = _rect_frame(ex, ey)
    sx = ex[0] ** 2 + ex[1] ** 2 + ex[2] ** 2
    sy = ey[0] ** 2 + ey[1] ** 2 + ey[2] ** 2
    for i in range(n):
        denom = d[i, 0] * nrm[0] + d[i, 1] * nrm[1] + d[i, 2] * nrm[2]
        if not denom < 0:
            continue
        t = ((centre[0] - o[i, 0]) * nrm[0] + (centre[1] - o[i, 1]) * nrm[1] + (centre[2] - o[i, 2]) * nrm[2]) / denom
        if not (t > 0 and t < tmax[i]):
            continue
        qx = o[i, 0] + d[i, 0] * t - centre[0]
        qy = o[i, 1] + d[i, 1] * t - centre[1]
        qz = o[i, 2] + d[i, 2] * t - centre[2]
        a = (qx * ex[0] + qy * ex[1] + qz * ex[2]) / sx
        b = (qx * ey[0] + qy * ey[1] + qz * ey[2]) / sy
        if max(abs(a), abs(b)) <= 1.0:
            out[i] = t
    return out


@_njit
def sphere_sample_lights(p, u, idx, centre, radius, radiance):
    """sphere_sample for points that each name their light idx (rows of centre, radius and
    radiance): (wi, dist, value = radiance x solid angle, pdf = 1 / solid angle, 0 inside)."""
    n = p.shape[0]
    c = np.empty((n, 3))
    r = np.empty(n)
    for i in range(n):
        j = idx[i]
        c[i, 0], c[i, 1], c[i, 2] = centre[j, 0], centre[j, 1], centre[j, 2]
        r[i] = radius[j]
    wi, dist, solid = sphere_sample(p, u, c, r)
    value = np.empty((n, 3))
    pdf = np.empty(n)
    for i in range(n):
        j = idx[i]
        for ch in range(3):
            value[i, ch] = radiance[j, ch] * solid[i]
        pdf[i] = 1.0 / solid[i] if solid[i] > 0 else 0.0
    return wi, dist, value, pdf


@_njit
def table_guide(cdf):
    """(V, L + 1) guide of a PickTable's cdf (V, L + 1): entry g of a row is the last position
    pos in [0, L - 1] with cdf[pos] <= g / L, so the pick of x in [g / L, (g + 1) / L) lies
    between entries g and g + 1 (table_pick searches one entry wider each side)."""
    v, m = cdf.shape
    nl = m - 1
    guide = np.zeros((v, nl + 1), np.int64)
    for r in range(v):
        pos = 0
        for g in range(nl + 1):
            x = g / nl
            while pos + 1 < nl and cdf[r, pos + 1] <= x:
                pos += 1
            guide[r, g] = pos
    return guide


@_njit
def table_pick(cdf, table, order, guide, rows, u):
    """Pick per point from its row of a PickTable: cdf (V, L + 1) over the lights in `order`,
    table (V, L) the pmfs, guide its table_guide.  Returns (light index, pmf)
    (lights.sampler.PickTable.sample): the last position with cdf[pos] <= u, as a binary search
    over the whole row finds it."""
    n = rows.shape[0]
    nl = order.shape[0]
    idx = np.zeros(n, np.int64)
    pmf = np.zeros(n)
    if nl == 0:
        return idx, pmf
    top = np.nextafter(1.0, 0.0)
    for i in range(n):
        r = rows[i]
        x = min(max(u[i], 0.0), top)
        g = min(int(x * nl), nl - 1)
        lo = guide[r, max(g - 1, 0)]  # last position with cdf[pos] <= x, in [lo, hi - 1]
        hi = min(guide[r, min(g + 2, nl)] + 1, nl)
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if cdf[r, mid] <= x:
                lo = mid
            else:
                hi = mid
        j = order[lo]
        idx[i] = j
        pmf[i] = table[r, j]
    return idx, pmf


@_njit
def lattice(u, k, strata):
    """integrator._lattice: (k N, D) copies; column 0 refined within its 1/strata cell
    by j / k, the other columns shifted by j times a rank-1 lattice step, both modulo 1."""
    n, dims = u.shape
    g = np.array([1.0, 0.7548776662466927, 0.5698402909980532, 0.4301597090019468])
    out = np.empty((k * n, dims))
    top = np.nextafter(1.0, 0.0)
    for j in range(k):
        for i in range(n):
            row = j * n + i
            cell = math.floor(u[i, 0] * strata)
            w = (u[i, 0] * strata - cell + j / k) % 1.0
            out[row, 0] = min((cell + w) / strata, top)
            for c in range(1, dims):
                out[row, c] = (u[i, c] + (j * g[c] / k) % 1.0) % 1.0
    return out


# -- the light BVH (lights.sampler.LightSampler.sample / pmf) --------------------------------
@_njit
def _importance(k, px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar):
    """LightSampler._node_importance of node k at one point (normal n when has_n)."""
    r = radius[k]
    dx, dy, dz = centre[k, 0] - px, centre[k, 1] - py, centre[k, 2] - pz
    dist2 = dx * dx + dy * dy + dz * dz
    imp = weight[k] / max(dist2, max(r * r, 1e-12))
    if has_n:
        dist = math.sqrt(dist2)
        if dist > r:
            cos_t = min(1.0, max(-1.0, (dx * nx + dy * ny + dz * nz) / dist))
            sin_b = min(1.0, max(0.0, r / dist))
            cos_b = math.sqrt(1.0 - sin_b * sin_b)
            sin_t = math.sqrt(max(1.0 - cos_t * cos_t, 0.0))
            bound = 1.0 if cos_t >= cos_b else cos_t * cos_b + sin_t * sin_b
            imp *= min(1.0, max(0.0, bound))
    li = leaf[k]
    if li >= 0 and planar[li] and dx * lnormal[li, 0] + dy * lnormal[li, 1] + dz * lnormal[li, 2] >= 0:
        imp = 0.0
    return imp


@_njit
def _p_tree(px, py, pz, nx, ny, nz, has_n, root, centre, radius, weight, leaf, lnormal, planar, inf_weight):
    tree = (
        _importance(root, px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar)
        if root >= 0
        else 0.0
    )
    tot = tree + inf_weight.sum()
    return (tree / tot if tot > 0 else 0.0), tot


@_njit
def bvh_sample(p, nrm, u, root, centre, radius, weight, left, right, leaf, lnormal, planar, inf_ids, inf_weight):
    """(light index, pick probability) per point by the light BVH (LightSampler.sample, its
    infinite lights first in [0, 1 - P(tree))); nrm with 0 rows: probes (no cosine bound)."""
    n = p.shape[0]
    idx = np.zeros(n, np.int64)
    pmf = np.zeros(n)
    has_n = nrm.shape[0] > 0
    top = np.nextafter(1.0, 0.0)
    ni = inf_ids.shape[0]
    for i in range(n):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        nx = nrm[i, 0] if has_n else 0.0
        ny = nrm[i, 1] if has_n else 0.0
        nz = nrm[i, 2] if has_n else 0.0
        uu = min(max(u[i], 0.0), top)
        pt, tot = _p_tree(
            px, py, pz, nx, ny, nz, has_n, root, centre, radius, weight, leaf, lnormal, planar, inf_weight
        )
        base = 0.0
        if ni > 0:
            c = 0.0
            j = ni - 1
            for jj in range(ni):
                c += inf_weight[jj] / tot if tot > 0 else 0.0
                if uu < c:
                    j = jj
                    break
            if uu < c:
                idx[i] = inf_ids[j]
                pmf[i] = inf_weight[j] / tot if tot > 0 else 0.0
                continue
            base = c
        if not (pt > 0) or root < 0:
            continue
        v = min(max((uu - base) / pt, 0.0), top)
        prob = pt
        k = root
        while leaf[k] < 0:
            a, b = left[k], right[k]
            ia = _importance(a, px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar)
            ib = _importance(b, px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar)
            t = ia + ib
            pl = ia / t if t > 0 else 0.5
            if v < pl:
                k = a
                q = pl
                v = v / (pl if pl > 0 else 1.0)
            else:
                k = b
                q = 1.0 - pl
                v = (v - pl) / (q if q > 0 else 1.0)
            v = min(max(v, 0.0), top)
            prob *= 0.0 if t <= 0 else q
        idx[i] = leaf[k]
        pmf[i] = prob
    return idx, pmf


@_njit
def bvh_pmf(
    p,
    nrm,
    lid,
    root,
    centre,
    radius,
    weight,
    left,
    right,
    leaf,
    lnormal,
    planar,
    inf_ids,
    inf_weight,
    leaf_node,
    infinite,
    path_node,
    path_side,
):
    """(N,) pick probability of light lid at each point (LightSampler.pmf)."""
    n = p.shape[0]
    out = np.zeros(n)
    has_n = nrm.shape[0] > 0
    for i in range(n):
        px, py, pz = p[i, 0], p[i, 1], p[i, 2]
        nx = nrm[i, 0] if has_n else 0.0
        ny = nrm[i, 1] if has_n else 0.0
        nz = nrm[i, 2] if has_n else 0.0
        pt, tot = _p_tree(
            px, py, pz, nx, ny, nz, has_n, root, centre, radius, weight, leaf, lnormal, planar, inf_weight
        )
        li = lid[i]
        for j in range(inf_ids.shape[0]):
            if inf_ids[j] == li:
                out[i] = inf_weight[j] / tot if tot > 0 else 0.0
        if leaf_node[li] < 0 or infinite[li]:
            continue
        prob = pt
        for lvl in range(path_node.shape[1]):
            k = path_node[li, lvl]
            if k < 0:
                break
            ia = _importance(left[k], px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar)
            ib = _importance(right[k], px, py, pz, nx, ny, nz, has_n, centre, radius, weight, leaf, lnormal, planar)
            t = ia + ib
            pl = ia / t if t > 0 else 0.5
            q = 1.0 - pl if path_side[li, lvl] == 1 else pl
            prob *= 0.0 if t <= 0 else q
        out[i] = prob
    return out


# -- per-cell pick tables at surfaces (lights.sampler.CellTables) ----------------------------
@_njit
def _cos_past(c, s, cb, sb):
    """cos(max(theta - beta, 0)) clipped at 0, from cos/sin of theta and of beta (both in [0, pi])."""
    if c >= cb:
        return 1.0
    return max(c * cb + s * sb, 0.0)


@_njit
def cell_importance(centres, bins, cell, lc, lr, lw, ln, planar, eps, axis_share):
    """CellTables' (C, L) importance of lights at cells of edge
    `cell` (centres (C, 3), normal bins (C,): 2 x dominant axis + (its sign < 0)); eps the
    floor of the cosine terms' product, axis_share the share of the cosine about the bin's axis."""
    nc = centres.shape[0]
    nl = lc.shape[0]
    out = np.zeros((nc, nl))
    half = 0.5 * math.sqrt(3.0) * cell
    ca, sa = 1.0 / math.sqrt(3.0), math.sqrt(2.0 / 3.0)  # the bin's half-angle
    for c in range(nc):
        cx, cy, cz = centres[c, 0], centres[c, 1], centres[c, 2]
        ax = bins[c] // 2
        sg = -1.0 if bins[c] % 2 == 1 else 1.0
        for j in range(nl):
            dx, dy, dz = lc[j, 0] - cx, lc[j, 1] - cy, lc[j, 2] - cz
            dist2 = dx * dx + dy * dy + dz * dz
            base = lw[j] / (dist2 + half * half + lr[j] * lr[j])
            reach = lr[j] + half
            recv = 1.0
            emit = 1.0
            if dist2 > reach * reach:
                dist = math.sqrt(dist2)
                sd = reach / dist
                cd = math.sqrt(1.0 - sd * sd)
                da = dx if ax == 0 else (dy if ax == 1 else dz)
                ct = min(max(sg * da / dist, -1.0), 1.0)
                st = math.sqrt(max(1.0 - ct * ct, 0.0))
                along = _cos_past(ct, st, cd, sd)
                cw, sw = ca * cd - sa * sd, sa * cd + ca * sd  # the bin's half-angle + delta
                cone = 1.0 if sw < 0 else _cos_past(ct, st, cw, sw)
                recv = axis_share * along + (1.0 - axis_share) * cone
                if planar[j]:
                    cp = min(max(-(dx * ln[j, 0] + dy * ln[j, 1] + dz * ln[j, 2]) / dist, -1.0), 1.0)
                    emit = _cos_past(cp, math.sqrt(max(1.0 - cp * cp, 0.0)), cd, sd)
            imp = base * max(recv * emit, eps)
            if planar[j]:
                off = lc[j, 0] * ln[j, 0] + lc[j, 1] * ln[j, 1] + lc[j, 2] * ln[j, 2]
                behind = True
                for k in range(8):
                    px = cx + cell * (0.5 if k & 4 else -0.5)
                    py = cy + cell * (0.5 if k & 2 else -0.5)
                    pz = cz + cell * (0.5 if k & 1 else -0.5)
                    if px * ln[j, 0] + py * ln[j, 1] + pz * ln[j, 2] - off > 0:
                        behind = False
                        break
                if behind:
                    imp = 0.0
            out[c, j] = imp
    return out


@_njit
def cell_tables(centres, bins, cell, lc, lr, lw, ln, planar, eps, axis_share, fin, n, inf_ids, inf_weight, order):
    """CellTables' rows in one pass: importance of the finite lights fin (cell_importance) and
    the infinite lights' weights, normalised per row into (table (C, n) pmfs, cdf (C, n + 1)
    over the lights in `order`, exactly 1 from the last positive bin on, or 0 for a row without
    any weight)."""
    imp = cell_importance(centres, bins, cell, lc, lr, lw, ln, planar, eps, axis_share)
    nc = centres.shape[0]
    table = np.zeros((nc, n))
    cdf = np.zeros((nc, n + 1))
    for c in range(nc):
        tot = 0.0
        for j in range(fin.shape[0]):
            v = imp[c, j]
            table[c, fin[j]] = v
            tot += v
        for j in range(inf_ids.shape[0]):
            table[c, inf_ids[j]] = inf_weight[j]
            tot += inf_weight[j]
        if tot > 0:
            acc = 0.0
            for j in range(n):
                table[c, j] /= tot
            last = n  # 1 from the end of the last positive bin on (sampling.closed_cdf)
            for k in range(n):
                acc += table[c, order[k]]
                cdf[c, k + 1] = acc
                if table[c, order[k]] > 0:
                    last = k + 1
            for k in range(last, n + 1):
                cdf[c, k] = 1.0
    return table, cdf


# -- the probe's light samples with their control variate (integrate._probe_direct) -----------
@_njit
def probe_direct_sums(val, free, wi, known, beta, rows, control, kl):
    """Per path i of n (sample j of kl at row j n + i): the mean over j of (val - b free) and of
    (val - b free) x wi, b = beta[rows[i]] where the sample's light is known, else 0, plus
    beta[rows[i]] x control[rows[i]] (L0-like rgb, then [channel, axis]).  Returns
    (direct0 (n, 3), direct1 (n, 3, 3))."""
    n = rows.shape[0]
    d0 = np.zeros((n, 3))
    d1 = np.zeros((n, 3, 3))
    for j in range(kl):
        for i in range(n):
            s = j * n + i
            b = beta[rows[i]] if known[s] else 0.0
            for c in range(3):
                v = val[s, c] - b * free[s, c]
                d0[i, c] += v
                for a in range(3):
                    d1[i, c, a] += v * wi[s, a]
    inv = 1.0 / kl
    for i in range(n):
        r = rows[i]
        for c in range(3):
            d0[i, c] = d0[i, c] * inv + beta[r] * control[r, c]
            for a in range(3):
                d1[i, c, a] = d1[i, c, a] * inv + beta[r] * control[r, 3 + 3 * c + a]
    return d0, d1


# -- ray queries (trace.Tracer.closest / occluded) -----------------------------------------------
@_njit
def closest_hits(o, d, prim_in, t_in, u_in, v_in, normal, plane, scale, tri_error):
    """The float64 hits of one Embree closest-hit batch (trace.Tracer.closest): per ray the
    triangle (-1 on a miss), the distance refined on the triangle's float64 plane where that
    agrees with Embree's t (as Tracer._refine after pass-through; inf on a miss), the triangle's offset term and
    the barycentrics (0 on a miss).  Inputs: Embree's primID / tfar / u / v (any width) and
    the tracer's per-triangle normal, plane offset, scale and error."""
    n = prim_in.shape[0]
    hit = np.empty(n, np.bool_)
    prim = np.empty(n, np.int64)
    t = np.empty(n)
    err = np.empty(n)
    bu = np.empty(n)
    bv = np.empty(n)
    for i in range(n):
        p = np.int64(prim_in[i])
        if p < 0:
            hit[i] = False
            prim[i] = -1
            t[i] = np.inf
            err[i] = 0.0
            bu[i] = 0.0
            bv[i] = 0.0
            continue
        t32 = np.float64(t_in[i])
        nx, ny, nz = normal[p, 0], normal[p, 1], normal[p, 2]
        den = nx * d[i, 0] + ny * d[i, 1] + nz * d[i, 2]
        num = plane[p] - (nx * o[i, 0] + ny * o[i, 1] + nz * o[i, 2])
        tt = t32
        if den != 0.0:
            tp = num / den
            if abs(tp - t32) <= 1e-3 * (t32 + scale[p]) + 1e-12:
                tt = tp
        hit[i] = True
        prim[i] = p
        t[i] = tt
        err[i] = tri_error[p]
        bu[i] = np.float64(u_in[i])
        bv[i] = np.float64(v_in[i])
    return hit, prim, t, err, bu, bv


@_njit
def _shadow_length(o, i, tm, far):
    """tmax tm of a shadow ray from o[i] less the float error bound at both ends (far if infinite)."""
    if math.isfinite(tm):
        return tm - 2.0 * FLOAT_ERROR * (2.0 * (abs(o[i, 0]) + abs(o[i, 1]) + abs(o[i, 2])) + 3.0 * tm)
    return far


@_njit
def shadow_lengths(o, tmax, far):
    """Per shadow ray (trace.Tracer.occluded): the float32 length handed to Embree, tmax less
    the float error bound at both ends 2 FLOAT_ERROR (2 |o|_1 + 3 tmax) (0 when that is not
    positive; `far` for an infinite tmax), and whether that length is positive."""
    n = tmax.shape[0]
    dist = np.empty(n, np.float32)
    live = np.empty(n, np.bool_)
    for i in range(n):
        s = _shadow_length(o, i, tmax[i], far)
        live[i] = s > 0
        dist[i] = max(s, 0.0)
    return dist, live


@_njit
def shadow_rows(o, wi, dist, idx, eps, far):
    """The shadow rays of rows idx of light samples from o (N, 3) toward wi (N, 3) at distance
    dist (N,): float32 origins and directions for Embree and, as shadow_lengths of
    tmax = dist - eps, the float32 lengths and whether each is positive."""
    k = idx.shape[0]
    o32 = np.empty((k, 3), np.float32)
    d32 = np.empty((k, 3), np.float32)
    length = np.empty(k, np.float32)
    live = np.empty(k, np.bool_)
    for j in range(k):
        i = idx[j]
        for c in range(3):
            o32[j, c] = o[i, c]
            d32[j, c] = wi[i, c]
        s = _shadow_length(o, i, dist[i] - eps, far)
        live[j] = s > 0
        length[j] = max(s, 0.0)
    return o32, d32, length, live


@_njit
def put_scaled(out, idx, keep, value, scale):
    """out[idx[j]] = value[idx[j]] * scale[j] where keep[j] (the light samples a shadow ray let
    through, integrator.ProbeIntegrator.light_sample)."""
    for j in range(idx.shape[0]):
        if keep[j]:
            i = idx[j]
            for c in range(3):
                out[i, c] = value[i, c] * scale[j]


@_njit
def as_float32(a):
    """(N, 3) float32 copy of float64 rows (what Embree takes)."""
    out = np.empty((a.shape[0], 3), np.float32)
    for i in range(a.shape[0]):
        out[i, 0] = a[i, 0]
        out[i, 1] = a[i, 1]
        out[i, 2] = a[i, 2]
    return out


# -- piecewise-constant 2D distributions (sampling.Distribution2D.sample) -----------------------
@_njit
def _last_at_most(a, lo, hi, x):
    """Largest index i in [lo, hi) with a[i] <= x, or lo - 1 (np.searchsorted(a, x, 'right') - 1
    on the slice, offset by lo)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo - 1


@_njit
def _clip_unit(r, top):
    if r < 0.0:
        return 0.0
    if r > top:
        return top
    return r  # nan stays nan, as np.clip


@_njit
def sample_2d(mcdf, mpmf, cond_cdf, cond_pmf, density, u):
    """Distribution2D.sample: the inversion of the marginal, then of the chosen row.  The marginal's cdf
    and pmf, the per-row cdf (H, W + 1) / pmf and the density per unit area; u (N, 2).  Returns
    ((N, 2) points, (N,) density).  Each search runs within its own row's cdf."""
    n = u.shape[0]
    h, w = cond_pmf.shape
    top = np.nextafter(1.0, 0.0)
    xy = np.empty((n, 2))
    dens = np.empty(n)
    nm = mpmf.shape[0]
    for i in range(n):
        uy = min(max(u[i, 1], 0.0), top)
        y = min(max(_last_at_most(mcdf, 0, mcdf.shape[0], uy), 0), nm - 1)
        vr = _clip_unit((uy - mcdf[y]) / mpmf[y], top)
        ux = min(max(u[i, 0], 0.0), top)
        x = min(max(_last_at_most(cond_cdf[y], 0, w, ux), 0), w - 1)
        ur = _clip_unit((ux - cond_cdf[y, x]) / cond_pmf[y, x], top)
        xy[i, 0] = (x + ur) / w
        xy[i, 1] = (y + vr) / h
        dens[i] = density[y, x]
    return xy, dens


@_njit
def triangle_frames(vertices, triangles):
    """Per triangle (trace.Tracer): unit normal of (v1 - v0) x (v2 - v0) (0 when degenerate),
    plane offset n . v0, the largest vertex coordinate magnitude and the offset term of
    trace.py's notes (2 FLOAT_ERROR max(0, m - g)), in one pass."""
    t = triangles.shape[0]
    normal = np.zeros((t, 3))
    plane = np.zeros(t)
    scale = np.zeros(t)
    err = np.zeros(t)
    for i in range(t):
        a, b, c = triangles[i, 0], triangles[i, 1], triangles[i, 2]
        e1x, e1y, e1z = (
            vertices[b, 0] - vertices[a, 0],
            vertices[b, 1] - vertices[a, 1],
            vertices[b, 2] - vertices[a, 2],
        )
        e2x, e2y, e2z = (
            vertices[c, 0] - vertices[a, 0],
            vertices[c, 1] - vertices[a, 1],
            vertices[c, 2] - vertices[a, 2],
        )
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        ln = math.sqrt(nx * nx + ny * ny + nz * nz)
        if ln > 0 and math.isfinite(ln):
            nx, ny, nz = nx / ln, ny / ln, nz / ln
        else:
            nx = ny = nz = 0.0
        normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
        plane[i] = nx * vertices[a, 0] + ny * vertices[a, 1] + nz * vertices[a, 2]
        m = 0.0
        s = 0.0
        gap = 0.0
        for k in range(3):
            lo = min(vertices[a, k], min(vertices[b, k], vertices[c, k]))
            hi = max(vertices[a, k], max(vertices[b, k], vertices[c, k]))
            s = max(s, max(abs(lo), abs(hi)))
            if not (lo <= 0.0 and hi >= 0.0):
                gap += min(abs(lo), abs(hi))
        for j in (a, b, c):
            m = max(m, abs(vertices[j, 0]) * abs(nx) + abs(vertices[j, 1]) * abs(ny) + abs(vertices[j, 2]) * abs(nz))
        scale[i] = s
        err[i] = 2.0 * FLOAT_ERROR * max(m - gap, 0.0)
    return normal, plane, scale, err


# -- per-probe accumulation (integrate.ProbeIntegrator._chunk) ------------------------------------
INV_4PI = 1.0 / (4.0 * math.pi)
INV_2PI = 1.0 / (2.0 * math.pi)


@_njit
def replicate_means(c0, w0, direct0, direct1, v, k, m):
    """(V, K, 12) replicate means of the probe estimates, straight from the per-path arrays
    (paths ordered probe, replicate, sample): per path, L0 += c0 + direct0 / 4pi and
    L1 += 2 c0 w0 + direct1 / 2pi, direct0 (N, 3) and direct1 (N, 3, 3) the path's light-sample
    average and its first moment (integrate.ProbeIntegrator._probe_direct)."""
    out = np.zeros((v, k, 12))
    for i in range(v * k * m):
        p = i // (k * m)
        r = (i // m) % k
        for c in range(3):
            out[p, r, c] += c0[i, c] + direct0[i, c] * INV_4PI
            for a in range(3):
                out[p, r, 3 + 3 * c + a] += 2.0 * c0[i, c] * w0[i, a] + direct1[i, c, a] * INV_2PI
    inv_m = 1.0 / m
    for p in range(v):
        for r in range(k):
            for q in range(12):
                out[p, r, q] *= inv_m
    return out
