"""Many lights at the probe: free-space lamps are exact (the control variate), half-shaded lamps
stay unbiased for any control coefficient with several stratified light samples per direction
sample (against the visible lamps' analytic L0 / L1), the pilot's visible share, and the
lattice that refines the pick's strata."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import UsdLux

from tests.support.scenes import material, new_stage, place, quad
from tests.support.stats import within_sigmas
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport import integrator as integrate
from usdlightvol.transport.integrator import ProbeIntegrator, _lattice
from usdlightvol.transport.trace import Tracer


def test_lattice_refines_the_pick_strata():
    m, k = 64, 4
    rng = np.random.default_rng(0)
    u = rng.random((m, 3))
    u[:, 0] = (np.arange(m) + rng.random(m)) / m  # one number per 1/m cell
    out = _lattice(u, k, m)
    assert out.shape == (k * m, 3)
    cells = np.floor(out[:, 0] * k * m).astype(int)
    assert sorted(cells.tolist()) == list(range(k * m))  # one per 1/(k m) cell
    # copy j of a number stays in its 1/m cell
    assert np.array_equal(np.floor(out[:, 0] * m).reshape(k, m), np.tile(np.floor(u[:, 0] * m), (k, 1)))
    assert np.all((out >= 0) & (out < 1))


def _lamps(n_side=6, radius=0.05, height=2.0, intensity=30.0):
    st = new_stage()
    xs = (np.arange(n_side) + 0.5) / n_side * 4 - 2
    centres = []
    for i, x in enumerate(xs):
        for j, z in enumerate(xs):
            lamp = place(UsdLux.SphereLight.Define(st, f"/Lamps/L{i}_{j}"), translate=(x, height, z))
            lamp.CreateRadiusAttr(radius)
            lamp.CreateIntensityAttr(intensity * (1 + (i + j) % 3))
            centres.append((x, height, z, intensity * (1 + (i + j) % 3)))
    return st, np.array(centres)


def _sphere_sh(pts, lamps, r=0.05):
    """Each sphere (radiance L, half-angle t) unoccluded: L0 = L (1 - cos t) / 2 and
    L1 = L sin^2 t / 2 toward it; (P, L) and (P, L, 3) per probe and lamp."""
    d = lamps[None, :, :3] - pts[:, None, :]
    dist = np.linalg.norm(d, axis=2)
    sin2 = (r / dist) ** 2
    L = lamps[None, :, 3]
    return L * (1 - np.sqrt(1 - sin2)) / 2, (L * sin2 / 2)[:, :, None] * d / dist[:, :, None]


def test_unshadowed_lamps_are_exact():
    """Free space: the probe's control variate leaves nothing to sample, so the bake equals
    the analytic sum (to rounding) with zero spread, whichever lamps were picked."""
    st, lamps = _lamps()
    scene = read_scene(st)
    pts = np.array([[0.1, 0.0, -0.3], [1.5, 1.2, 1.0], [-1.0, 1.7, 0.4]])
    l0, l1 = _sphere_sh(pts, lamps)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 256, seed=2, threads=1)
    res = integ.run(pts - scene.origin, "/probe")
    # (the lamps' radius and position are float32 attributes: 1e-6)
    np.testing.assert_allclose(res.L0[:, 0], l0.sum(axis=1), rtol=1e-6)
    np.testing.assert_allclose(res.L1[:, 0, :], l1.sum(axis=1), rtol=1e-6, atol=1e-9 * l0.sum())
    assert np.all(res.se_L1 < 1e-9 * l0.sum())


def _half_shaded():
    """The lamps over a black plane at y = 1 covering x < 0, and probes below it that see
    exactly the lamps whose segment crosses y = 1 at x > 0 (each with a margin of several lamp
    radii), with the analytic L0, L1 of those."""
    st, lamps = _lamps()
    quad(st, "/Shade", (-50.0, 1.0, 0.0), 50.0, normal_axis=1, up=False, mat=material(st, "/Black", (0, 0, 0)))
    pts = np.array([[0.5, 0.0, -0.3], [-0.2, 0.0, 0.4], [0.3, 0.5, 0.2]])
    l0, l1 = _sphere_sh(pts, lamps)
    f = (1.0 - pts[:, 1:2]) / (lamps[None, :, 1] - pts[:, 1:2])  # where the segment meets y = 1
    cross = pts[:, 0:1] + f * (lamps[None, :, 0] - pts[:, 0:1])
    assert np.all(np.abs(cross) > 0.05)
    seen = cross > 0
    assert np.all(seen.any(axis=1) & ~seen.all(axis=1))
    return st, pts, (l0 * seen).sum(axis=1), (l1 * seen[:, :, None]).sum(axis=1)


@pytest.mark.parametrize("beta", [None, 0.0, 0.5, 1.0])
def test_shaded_lamps_are_unbiased_for_any_control_coefficient(monkeypatch, beta):
    """Half the lamps hidden: several stratified light samples per direction sample (the
    pilot saw shadow), with the pilot's coefficient or a fixed one, against the visible lamps'
    analytic sum: 4 standard errors (L1's must be > 0) plus, for L0, one pick's share of the
    unoccluded L0 (the stratified picks in the tree's spatial order can find the visible lamps
    in the same number in every replicate, a spread of 0 around a count that is right only on
    average)."""
    st, pts, l0_ref, l1_ref = _half_shaded()
    scene = read_scene(st)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 2048, seed=3, threads=1)
    assert integ.probe_light_samples == integrate.PROBE_LIGHT_SAMPLES > 1
    _, lamps = _lamps()
    one_pick = _sphere_sh(pts, lamps)[0].sum(axis=1) / (integrate.PROBE_LIGHT_SAMPLES * integ.per_replicate)
    used = []
    orig = integ.light_sample

    def spy(o, ns, *args, **kw):
        used.append(len(o))
        return orig(o, ns, *args, **kw)

    monkeypatch.setattr(integ, "light_sample", spy)
    if beta is not None:
        monkeypatch.setattr(integ, "_visible_share", lambda pts, *a: np.full(len(pts), beta))
    res = integ.run(pts - scene.origin, "/probe")
    if beta is None or 0 < beta < 1:  # shadow seen: several samples per direction
        assert integrate.PROBE_LIGHT_SAMPLES * len(pts) * integ.samples in used
    se0, se1 = res.se_L0[:, 0], res.se_L1[:, 0, :]
    assert np.all(se1 > 0)
    assert within_sigmas(res.L0[:, 0], l0_ref, se0, 4, slack=one_pick)
    assert within_sigmas(res.L1[:, 0, :], l1_ref, se1, 4)


def test_pilot_measures_the_visible_share():
    """The pilot's visible share of each probe's lamps against the analytic share of L0."""
    st, pts, l0_ref, _ = _half_shaded()
    scene = read_scene(st)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 64, seed=0, threads=1)
    p = pts - scene.origin
    share = integ._visible_share(p, integ.sampler.table(p, integ.lightset), "/probe", np.random.default_rng(0))
    _, lamps = _lamps()
    total = _sphere_sh(pts, lamps)[0].sum(axis=1)
    # PILOT_RAYS stratified picks by L0: the share is within a couple of strata of the truth
    assert np.allclose(share, l0_ref / total, atol=3.0 / integrate.PILOT_RAYS)


@pytest.mark.parametrize("cells", [True, False])
def test_lamps_over_a_floor_against_quadrature(monkeypatch, cells):
    """36 lamps over a grey floor, the floor's light picked from cell tables (or the tree):
    the probes' L0 and L1 against the lamps' analytic sum plus the floor's single bounce by
    quadrature (its irradiance from each sphere, wholly above its horizon, is
    pi L sin^2 t cos; nothing else is there to bounce from), within 4 standard errors + 0.1%."""
    st, lamps = _lamps()
    rho = 0.5
    quad(st, "/Floor", (0, 0, 0), 4.0, normal_axis=1, up=True, mat=material(st, "/G", (rho,) * 3))
    scene = read_scene(st)
    if not cells:
        monkeypatch.setattr(integrate, "surface_cell_size", lambda *a: None)
    pts = np.array([[0.3, 0.5, -0.2], [1.8, 1.0, 0.9], [-2.5, 1.5, 3.0]])
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 2048, seed=4, threads=1)
    assert (integ.sampler.cells is not None) == cells
    res = integ.run(pts - scene.origin, "/probe")
    k, r = 400, 0.05
    s = (np.arange(k) + 0.5) / k * 8 - 4
    X, Z = np.meshgrid(s, s)
    x = np.stack([X.ravel(), np.zeros(X.size), Z.ravel()], 1)
    v = lamps[None, :, :3] - x[:, None, :]
    dist = np.linalg.norm(v, axis=2)
    e = (np.pi * lamps[None, :, 3] * (r / dist) ** 2 * v[:, :, 1] / dist).sum(axis=1)  # irradiance
    lo = rho / np.pi * e
    l0, l1 = _sphere_sh(pts, lamps)
    for i, p in enumerate(pts):
        w = x - p
        dw = np.linalg.norm(w, axis=1)
        solid = p[1] / dw * (8 / k) ** 2 / dw**2
        ref0 = l0[i].sum() + (lo * solid).sum() / (4 * np.pi)
        ref1 = l1[i].sum(axis=0) + (lo[:, None] * solid[:, None] * w / dw[:, None]).sum(axis=0) / (2 * np.pi)
        assert within_sigmas(res.L0[i, 0], ref0, res.se_L0[i, 0], 4, slack=1e-3 * ref0)
        assert within_sigmas(res.L1[i, 0], ref1, res.se_L1[i, 0], 4, slack=1e-3 * ref0)
        assert res.se_L0[i, 0] > 0
