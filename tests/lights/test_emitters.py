"""Emissive triangles as lights: the power-weighted pick (chi-square), uniform points by area,
the solid-angle pdf against hits, and a small emissive quad against quadrature."""

import numpy as np
import pytest

from tests.support.scenes import material, mesh, new_stage, probe_sh, quad
from tests.support.stats import chi_square
from usdlightvol.lights.emitters import emissive_lights
from usdlightvol.scene.scene import read_scene


def _two_quads_stage():
    st = new_stage()
    quad(st, "/A", (0, 2, 0), 0.5, normal_axis=1, up=False, mat=material(st, "/EA", (0, 0, 0), (4.0, 4.0, 4.0)))
    # a triangle fan of unequal triangles with two radiances, double-sided
    pts = [(-1, 1.5, -1), (1, 1.5, -1), (1.5, 1.5, 1), (-1, 1.5, 0.5)]
    mesh(st, "/B", pts, [[0, 1, 2, 3]], material(st, "/EB", (0, 0, 0), (1.0, 2.0, 3.0)), double_sided=True)
    return st


def test_one_light_per_emissive_prim_with_area_pi_power():
    scene = read_scene(_two_quads_stage())
    lights = emissive_lights(scene)
    assert [light.path for light in lights] == ["/A", "/B"]
    a, b = lights
    assert np.allclose(a.power(), 4.0 * 1.0 * np.pi)  # 1 m^2, one-sided
    v = np.array([(-1, -1), (1, -1), (1.5, 1), (-1, 0.5)], float)
    area_b = 0.5 * abs(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1)))
    assert np.allclose(b.power(), np.array([1.0, 2.0, 3.0]) * area_b * np.pi * 2)


def test_triangle_pick_chi_square_and_uniform_area():
    scene = read_scene(_two_quads_stage())
    b = emissive_lights(scene)[1]
    n = 200_000
    p = np.tile([0.1, 0.0, 0.2], (n, 1))
    u = np.random.default_rng(1).random((n, 2))
    i, pmf, rem = b.dist.sample(u[:, 0])
    counts = np.bincount(i, minlength=len(b.tris))
    expected = b.areas / b.areas.sum() * n  # one radiance per mesh: power ~ area
    assert chi_square(counts, expected) > 1e-3
    assert np.allclose(pmf, b.dist.pmf[i])
    # points uniform on the mesh: the share below z = 0 is the clipped polygon's area share
    s = b.sample(p, u)
    q = p + s.wi * s.dist[:, None] + scene.origin
    assert np.allclose(q[:, 1], 1.5, atol=1e-9)
    lower = np.array([(-1, -1), (1, -1), (1.25, 0), (-1, 0)], float)
    assert (q[:, 2] < 0).mean() == pytest.approx(_area(lower) / area_b_total(), abs=0.005)


def _area(v):
    return 0.5 * abs(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1)))


def area_b_total():
    return _area(np.array([(-1, -1), (1, -1), (1.5, 1), (-1, 0.5)], float))


def test_sample_pdf_matches_pdf_hit():
    scene = read_scene(_two_quads_stage())
    a = emissive_lights(scene)[0]
    n = 20_000
    p = np.tile([0.2, 0.0, -0.1], (n, 1))
    s = a.sample(p, np.random.default_rng(2).random((n, 2)))
    ok = s.pdf > 0
    assert ok.all()  # the receiver is on the emitting side
    # which triangle each sample lies on: the one whose plane point is inside
    tri = a.tris[np.argmax([_inside(a, j, p + s.wi * s.dist[:, None]) for j in range(len(a.tris))], axis=0)]
    assert np.allclose(a.pdf_hit(tri, s.dist, s.wi), s.pdf, rtol=1e-9)
    assert np.allclose(s.value * s.pdf[:, None], 4.0)
    # a receiver behind a one-sided emitter gets nothing
    back = a.sample(np.tile([0.0, 3.0, 0.0], (10, 1)), np.random.default_rng(3).random((10, 2)))
    assert np.all(back.pdf == 0) and np.all(back.value == 0)


def _inside(light, j, q):
    v0, e1, e2 = light.v0[j], light.e1[j], light.e2[j]
    m = np.array([e1, e2]).T
    ab = np.linalg.lstsq(m, (q - v0).T, rcond=None)[0]
    return (ab[0] >= -1e-9) & (ab[1] >= -1e-9) & (ab.sum(axis=0) <= 1 + 1e-9)


def _quad_reference(p, Le, half, y):
    k = 400
    s = (np.arange(k) + 0.5) / k * 2 * half - half
    X, Z = np.meshgrid(s, s)
    q = np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], 1)
    v = q - p
    r = np.linalg.norm(v, axis=1)
    w = v / r[:, None]
    dw = np.maximum(w[:, 1], 0) * (2 * half / k) ** 2 / r**2
    return Le * dw.sum() / (4 * np.pi), Le * (w * dw[:, None]).sum(0) / (2 * np.pi)


def test_small_emissive_quad_by_quadrature():
    """A 0.5 m emissive quad, the only light: L0 and L1 at probes against quadrature (1%)."""
    Le, half, y = 10.0, 0.25, 1.5
    st = new_stage()
    quad(st, "/Glow", (0, y, 0), half, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (Le,) * 3))
    pts = np.array([[0, 0, 0], [0.8, 0.5, -0.6], [-0.3, 1.2, 0.2], [2.0, 1.4, 0.0]])
    L0, L1, _ = probe_sh(st, pts, samples=1024)
    for p, l0, l1 in zip(pts, L0, L1):
        r0, r1 = _quad_reference(p, Le, half, y)
        assert l0[0] == pytest.approx(r0, rel=0.01)
        assert np.allclose(l1[0], r1, rtol=0.01, atol=0.01 * r0)


def test_furnace_of_six_emissive_prims():
    """A closed box whose six walls are separate emissive prims (six lights, MIS at every
    vertex against hits on any of them): radiance Le / (1 - a) everywhere inside, L1 = 0."""
    a = 0.5
    st = new_stage()
    mat = material(st, "/M", (a,) * 3, (1.0, 1.0, 1.0))
    for i, (axis, side) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]):
        c = [0.0, 0.0, 0.0]
        c[axis] = -side * 1.0
        quad(st, f"/W{i}", c, 1.0, normal_axis=axis, up=side > 0, mat=mat)
    scene = read_scene(st)
    assert len(emissive_lights(scene)) == 6
    L0, L1, _ = probe_sh(st, [[0, 0, 0], [0.5, -0.3, 0.6]], samples=4096)
    assert np.allclose(L0, 1.0 / (1.0 - a), rtol=0.02), L0
    assert np.abs(L1).max() < 0.03 * 2.0
