"""Ray offsets from the local floating-point error (trace.py): no leaks past thin gaps when far
geometry exists, no self-intersection far from the bake origin, shadow rays that end on a surface."""

import numpy as np
import pytest
from pxr import UsdLux

from tests.support.bench import cases
from tests.support.scenes import cube, material, mesh, new_stage, place, probe_sh, volume
from usdlightvol.numeric import sampling
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer, offset_along

FAR = cases.FAR  # the far triangle, 5 km away


def _bake(stage, samples=256):
    scene = read_scene(stage)
    vol = scene.volumes[0]
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), samples, seed=3)
    return integ.run(vol.centres_world() - scene.origin, vol.path), scene


def test_far_triangle_does_not_open_a_2cm_gap():
    """The issue's case: one small triangle 5 km away must not make the ceiling leak."""
    lit, _ = _bake(cases.leak_stage(room=False))
    closed, scene = _bake(cases.leak_stage(room=True))
    unoccluded = lit.L0.mean()
    assert unoccluded > 0.1
    assert closed.L0.mean() <= 1e-3 * unoccluded, closed.L0.mean() / unoccluded
    tracer = Tracer(scene.vertices, scene.triangles)
    assert tracer.epsilon < 1e-5  # the far triangle does not set the offsets near the volume


def test_lit_floor_far_from_the_origin_reads_as_at_the_origin():
    """No self-shadowing acne on a floor 5 km from the bake frame's origin."""
    values = []
    for offset in ((0, 0, 0), (FAR, 0, FAR)):
        st, o = cases.lit_floor(offset)
        scene = read_scene(st)
        assert np.abs(scene.vertices).max() > 0.99 * np.abs(o).max()  # the floor is far in the bake frame
        pts = o + np.array([[0.0, 1.0, 0.0], [0.7, 0.4, -0.5]])
        L0, _, _ = probe_sh(st, pts, samples=1024, max_depth=1)
        values.append(L0)
    near, far = values
    # the floor's share: diffuse floor radiance 0.5 E / pi over most of the lower hemisphere
    floor = near[:, 0] - 1.0 / (4 * np.pi)
    assert np.all(floor > 0.3 * near[:, 0])
    assert np.allclose(far, near, rtol=0.01), (far, near)


def test_no_self_hits_far_from_the_origin_and_on_huge_triangles():
    """Rays leaving offset hit points never hit the surface they left: a floor 5 km away, and a
    10 km tilted triangle passing 1 m from the origin (its own vertex magnitudes matter there)."""
    rng = np.random.default_rng(7)
    big = np.array([[-5000.0, -2.0, -5000.0], [5000.0, 300.0, -5000.0], [0.0, -151.0, 5000.0]])
    cases = [
        (np.array([[FAR - 5, 0, FAR - 5], [FAR + 5, 0, FAR - 5], [FAR, 0, FAR + 5]]), (FAR, 2.0, FAR)),
        (big, (0.0, 3.0, 0.0)),
    ]
    for verts, above in cases:
        tracer = Tracer(verts, np.array([[0, 2, 1]]))  # front faces up
        n = 20000
        o = np.array(above) + rng.uniform(-1.0, 1.0, (n, 3))
        d = np.array([0.0, -1.0, 0.0]) + rng.uniform(-0.3, 0.3, (n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        h = tracer.closest(o, d)
        assert h.hit.mean() > 0.99
        x = o[h.hit] + d[h.hit] * h.t[h.hit, None]
        ng = np.cross(verts[2] - verts[0], verts[1] - verts[0])
        ng = np.tile(ng / np.linalg.norm(ng), (len(x), 1))
        up = sampling.cosine_hemisphere(rng.random((len(x), 2)), ng)
        for eps in (h.error[h.hit], tracer.epsilon):
            start = offset_along(x, ng, eps)
            assert not tracer.closest(start, up).hit.any()
            assert not tracer.occluded(start, up, np.full(len(x), 10.0)).any()
        # and the offset stays local: under a millimetre per kilometre of |p|_1, plus the
        # triangle's own term (0 for the far floor, which is small for its distance)
        gap = np.einsum("ij,ij->i", offset_along(x, ng, h.error[h.hit]) - x, ng)
        assert np.all(gap < 1e-6 * np.abs(x).sum(axis=1) + h.error[h.hit] + 1e-12)
    assert cases and Tracer(cases[0][0], np.array([[0, 2, 1]])).epsilon < 1e-20


def test_shadow_rays_end_short_of_a_far_surface_but_see_a_blocker_2cm_before_it():
    verts = np.array(
        [
            [FAR - 1, 0, FAR - 1],
            [FAR + 1, 0, FAR - 1],
            [FAR, 0, FAR + 1],  # target
            [FAR - 3, 0.02, FAR - 3],
            [FAR + 3, 0.02, FAR - 3],
            [FAR, 0.02, FAR + 3],
        ]
    )  # blocker
    rng = np.random.default_rng(3)
    b = rng.dirichlet([1, 1, 1], 5000)
    end = b @ verts[:3]
    o = np.array([FAR, 3.0, FAR]) + rng.uniform(-0.5, 0.5, (len(end), 3))
    dist = np.linalg.norm(end - o, axis=1)
    d = (end - o) / dist[:, None]
    target_only = Tracer(verts[:3], np.array([[0, 2, 1]]))
    both = Tracer(verts, np.array([[0, 2, 1], [3, 5, 4]]))
    assert not target_only.occluded(o, d, dist).any()
    assert both.occluded(o, d, dist).all()


@pytest.mark.parametrize("far", [False, True])
def test_thin_ceiling_blocks_with_or_without_far_geometry(far):
    st = new_stage()
    cases.lit_room(st, room=True, far_triangle=far)
    res, _ = _bake(st, samples=64)
    assert np.all(res.L0 == 0.0)


def test_a_light_flush_with_the_ceiling_still_lights_the_room():
    """A RectLight exactly in the ceiling's plane: its shadow rays end on the ceiling and must
    not be blocked by it (the far end is shortened by the local bound), far triangle or not."""
    got = []
    for y in (1.0, 0.999):
        st = new_stage()
        cube(st, "/Room", size=2.0, inward=True, mat=material(st, "/M", (0.0,) * 3))
        mesh(st, "/Far", [(FAR, 0, 0), (FAR + 0.5, 0, 0), (FAR, 0.5, 0)], [[0, 1, 2]])
        light = place(UsdLux.RectLight.Define(st, "/Light"), translate=(0, y, 0), rotate=(-90, 0, 0))
        light.CreateWidthAttr(0.5)
        light.CreateHeightAttr(0.5)
        volume(st, "/Vol", size=(1.8, 1.8, 1.8), resolution=(3, 3, 3))
        res, _ = _bake(st, samples=64)
        got.append(res.L0[:, 0])
    assert np.all(got[0] > 0)
    assert np.allclose(got[0], got[1], rtol=0.01)
