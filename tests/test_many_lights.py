"""Many lights at the probe: several stratified light samples per direction sample stay
unbiased (free-space lamps against their analytic L0 / L1) and refine the pick's strata."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import UsdLux

from scenes import new_stage, place
from usdlightvol import integrate, kernels
from usdlightvol.integrate import ProbeIntegrator, _lattice
from usdlightvol.scene import read_scene
from usdlightvol.trace import Tracer


@pytest.mark.parametrize("compiled", [True, False])
def test_lattice_refines_the_pick_strata(compiled):
    saved = kernels.ENABLED
    kernels.ENABLED = compiled and kernels.COMPILED
    try:
        m, k = 64, 4
        rng = np.random.default_rng(0)
        u = rng.random((m, 3))
        u[:, 0] = (np.arange(m) + rng.random(m)) / m              # one number per 1/m cell
        out = _lattice(u, k, m)
    finally:
        kernels.ENABLED = saved
    assert out.shape == (k * m, 3)
    cells = np.floor(out[:, 0] * k * m).astype(int)
    assert sorted(cells.tolist()) == list(range(k * m))           # one per 1/(k m) cell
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


def test_several_probe_light_samples_are_unbiased():
    st, lamps = _lamps()
    scene = read_scene(st)
    pts = np.array([[0.1, 0.0, -0.3], [1.5, 1.2, 1.0], [-1.0, 1.7, 0.4]])
    # analytic: each sphere (radiance L, half-angle theta) gives L0 = L (1 - cos) / 2 and
    # L1 = L sin^2 / 2 along the axis toward it
    r = 0.05
    d = lamps[:, None, :3] - pts[None, :, :]
    dist = np.linalg.norm(d, axis=2)
    sin2 = (r / dist) ** 2
    L = lamps[:, 3:4]
    L0_ref = (L * (1 - np.sqrt(1 - sin2)) / 2).sum(axis=0)
    L1_ref = ((L * sin2 / 2)[:, :, None] * d / dist[:, :, None]).sum(axis=0)
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 512, seed=2, threads=1)
    assert integ.probe_light_samples == integrate.PROBE_LIGHT_SAMPLES > 1
    res = integ.run(pts - scene.origin, "/probe")
    se0 = res.se_L0[:, 0]
    assert np.all(np.abs(res.L0[:, 0] - L0_ref) <= 4 * se0 + 1e-9 * L0_ref)
    se1 = res.se_L1[:, 0, :]
    assert np.all(np.abs(res.L1[:, 0, :] - L1_ref) <= 4 * se1)
    assert np.all(se1 > 0)
