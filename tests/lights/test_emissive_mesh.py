"""Exact checks of emitters.EmissiveMesh found missing by mutation testing: a mesh of unequal
triangles (sizes, radiances, one- and two-sided, one tilted) worked out by hand, its pick
probabilities, power, bounds, sample pdf and value, pdf_hit, and the textured emission."""

import numpy as np
import pytest

from tests.support.scenes import material, new_stage, quad, textured_material, uv_quad, write_image
from usdlightvol.lights.emitters import EmissiveMesh, emissive_lights
from usdlightvol.scene.scene import read_scene

PI = np.pi
# triangles 0, 1, 2 emit; 3 is black (not part of the light)
VERTS = np.array(
    [
        [0, 0, 0],
        [2, 0, 0],
        [0, 0, 1],  # 0: area 1, normal -Y, one-sided
        [3, 0, 0],
        [4, 0, 0],
        [3, 0, 0.5],  # 1: area 1/4, normal -Y, two-sided
        [0, 1, 0],
        [0, 1, 3],
        [0, 2, 0],  # 2: area 3/2, normal -X, one-sided
        [5, 5, 5],
        [6, 5, 5],
        [5, 6, 5],
    ],
    float,
)  # 3
TRIS = np.arange(12).reshape(4, 3)
LE = np.array([[1.0, 2.0, 3.0], [4.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0]])
TWO = np.array([False, True, False, False])
AREA = np.array([1.0, 0.25, 1.5])
NORMAL = np.array([[0, -1.0, 0], [0, -1.0, 0], [-1.0, 0, 0]])
WATTS = np.array([6.0 * 1.0, 4.0 * 0.25 * 2, 1.5 * 1.5]) * PI  # sum(Le) x area x pi (x 2 two-sided)
CENTROID = np.array([[2 / 3, 0, 1 / 3], [10 / 3, 0, 1 / 6], [0, 4 / 3, 1]])


def _light(scale=1.0, tris=(2, 0, 1)):
    return EmissiveMesh("/M", np.array(tris), VERTS, TRIS, LE * scale, TWO)


def test_geometry_pick_probabilities_power_and_radiance_by_hand():
    light = _light()
    assert light.tris.tolist() == [0, 1, 2]  # sorted
    assert np.allclose(light.areas, AREA, rtol=1e-15) and np.allclose(light.normals, NORMAL, rtol=0, atol=1e-15)
    assert np.allclose(light.dist.pmf, WATTS / WATTS.sum(), rtol=1e-14)
    assert np.allclose(light.power(), np.array([3.75, 2.75, 3.75]) * PI, rtol=1e-14)
    # radiance: the largest of each channel over the triangles
    assert light.radiance.shape == (3,) and light.radiance.tolist() == [4.0, 2.0, 3.0]


@pytest.mark.parametrize("scale", [1.0, 1e-3])
def test_bounds_are_the_power_weighted_centroid_and_the_farthest_corner(scale):
    """The centre does not depend on the overall power (scale 1e-3: total under 1 W)."""
    centre, radius = _light(scale).bounds()
    expect = (CENTROID * (WATTS / WATTS.sum())[:, None]).sum(axis=0)
    assert np.allclose(centre, expect, rtol=1e-14)
    assert radius == pytest.approx(np.linalg.norm(VERTS[:9] - expect, axis=1).max(), rel=1e-14)


def test_the_radius_reaches_the_third_corner():
    """One long triangle whose farthest corner from its centroid is v0 + e2."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 4]], float)
    light = EmissiveMesh("/T", np.array([0]), verts, np.array([[0, 1, 2]]), np.ones((1, 3)), np.array([False]))
    centre, radius = light.bounds()
    assert np.allclose(centre, [1 / 3, 0, 4 / 3], rtol=1e-15)
    assert radius == pytest.approx(np.hypot(1 / 3, 8 / 3), rel=1e-15)


def test_a_black_mesh_is_centred_on_its_triangles_mean_centroid():
    light = _light(0.0)
    centre, radius = light.bounds()
    assert np.allclose(centre, CENTROID.mean(axis=0), rtol=1e-14)
    assert radius == pytest.approx(np.linalg.norm(VERTS[:9] - CENTROID.mean(axis=0), axis=1).max(), rel=1e-14)
    assert np.allclose(light.dist.pmf, 1 / 3) and np.all(light.power() == 0)


def _which_triangle(q):
    """Index (0, 1, 2) of the triangle each point q lies on (by the plane and the box)."""
    on0 = (np.abs(q[:, 1]) < 1e-12) & (q[:, 0] < 2 + 1e-12)
    on1 = (np.abs(q[:, 1]) < 1e-12) & (q[:, 0] > 3 - 1e-12)
    on2 = np.abs(q[:, 0]) < 1e-12
    assert np.all(on0.astype(int) + on1 + on2 >= 1)
    return np.where(on1, 1, np.where(on2, 2, 0))


@pytest.mark.parametrize("p", [(1.0, -1.0, 0.3), (3.3, 1.0, 0.2), (-0.5, 1.5, 0.4)])
def test_sample_pdf_and_value_for_each_triangle_and_side(p):
    """pdf = P(tri) / area x d^2 / |cos|, value = Le / pdf on the emitting side, 0 behind a
    one-sided triangle (below y = 0 sees the fronts of 0 and 1, above only 1, which is
    two-sided; x < 0 sees the front of 2)."""
    light = _light()
    n = 4000
    pts = np.tile(p, (n, 1))
    s = light.sample(pts, np.random.default_rng(5).random((n, 2)))
    q = pts + s.wi * s.dist[:, None]
    k = _which_triangle(q)
    assert set(np.unique(k)) == {0, 1, 2}
    cos = -(s.wi * NORMAL[k]).sum(axis=1)
    front = np.where(TWO[k], np.abs(cos), cos) > 0
    expect = np.where(front, (WATTS / WATTS.sum())[k] / AREA[k] * s.dist**2 / np.abs(cos), 0.0)
    assert np.allclose(s.pdf, expect, rtol=1e-12, atol=0)
    assert np.allclose(
        s.value, np.where(front[:, None], LE[k] / np.where(front, expect, 1.0)[:, None], 0.0), rtol=1e-12, atol=0
    )
    assert np.allclose(np.linalg.norm(s.wi, axis=1), 1.0) and np.allclose(s.dist, np.linalg.norm(q - pts, axis=1))
    # the sides each receiver sees (one-sided 0 from above, 2 from x > 0 are dark)
    seen = {(1.0, -1.0, 0.3): {0, 1}, (3.3, 1.0, 0.2): {1}, (-0.5, 1.5, 0.4): {1, 2}}[p]
    assert set(np.unique(k[s.pdf > 0])) == seen


def test_a_receiver_in_the_emitters_plane_gets_nothing():
    light = _light(tris=(0, 1))
    s = light.sample(np.tile([1.0, 0.0, 5.0], (500, 1)), np.random.default_rng(6).random((500, 2)))
    assert np.all(s.pdf == 0) and np.all(s.value == 0)


def test_pdf_hit_by_hand():
    light = _light()
    d = np.array([[0.6, -0.8, 0.0], [0.0, 0.6, -0.8], [-0.28, 0.0, -0.96], [0.0, 0.0, 1.0], [1.0, 0, 0]])
    tri = np.array([0, 1, 2, 1, 0])
    t = np.array([2.0, 0.5, 3.0, 1.0, 1.5])
    cos = np.array([0.8, 0.6, 0.28, 0.0, 0.0])  # the last two graze their triangle: pdf 0
    pmf = WATTS / WATTS.sum()
    with np.errstate(divide="ignore"):
        expect = np.where(cos > 0, pmf[tri] / AREA[tri] * t * t / cos, 0.0)
    assert np.allclose(light.pdf_hit(tri, t, d), expect, rtol=1e-14, atol=0)
    # triangles that are not this light's (black, beyond the last, before the first): 0
    for other in ([3], [99]):
        assert light.pdf_hit(np.array(other), np.array([1.0]), np.array([[0.0, -1.0, 0.0]])).tolist() == [0.0]
    late = EmissiveMesh("/M", np.array([1, 2]), VERTS, TRIS, LE, TWO)
    assert late.pdf_hit(np.array([0, 2]), np.array([1.0, 1.0]), np.array([[0.0, -1.0, 0.0]] * 2))[0] == 0.0
    single = EmissiveMesh("/M", np.array([1]), VERTS, TRIS, LE, TWO)
    got = single.pdf_hit(np.array([0, 1, 2]), np.ones(3), np.array([[0.0, -1.0, 0.0]] * 3))
    assert got.tolist() == [0.0, 1.0 / 0.25, 0.0]


def test_pdf_is_not_offered():
    with pytest.raises(NotImplementedError, match="^emissive triangles are found by tracing: use pdf_hit$"):
        _light().pdf(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]))


def test_only_prims_that_emit_are_lights():
    st = new_stage()
    quad(st, "/Dim", (0, 2, 0), 0.5, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (0.0, 0.5, 0.0)))
    quad(st, "/Grey", (0, -1, 0), 0.5, mat=material(st, "/G", (0.5, 0.5, 0.5)))
    lights = emissive_lights(read_scene(st))
    assert [light.path for light in lights] == ["/Dim"]
    assert lights[0].radiance.tolist() == [0.0, 0.5, 0.0]


def test_textured_emission_is_read_at_the_sampled_point(tmp_path):
    """A floor whose emission texture is red for x < 0 and green for x > 0 (each of its two
    triangles crosses x = 0, so their means are mixed): a sample's Le = value x pdf is the
    colour of the half it lands in."""
    img = np.zeros((4, 256, 3), np.float32)
    img[:, :128, 0] = 1.0
    img[:, 128:, 1] = 1.0
    write_image(tmp_path / "rg.exr", img)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(
        st, "/M", "./rg.exr", output="emissiveColor", wrap=("clamp", "clamp"), diffuse=(0.0, 0.0, 0.0)
    )
    uv_quad(st, "/Floor", [(-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)], [(0, 0), (0, 1), (1, 1), (1, 0)], mat)
    scene = read_scene(st)
    (light,) = emissive_lights(scene)
    assert np.all(light.le[:, :2] > 0.2)  # each triangle's mean mixes both colours
    n = 2000
    p = np.tile(np.array([0.1, 0.5, 0.2]) - scene.origin, (n, 1))
    s = light.sample(p, np.random.default_rng(7).random((n, 2)))
    x = (p + s.wi * s.dist[:, None] + scene.origin)[:, 0]
    le = s.value * s.pdf[:, None]
    far = np.abs(x) > 0.05
    assert far.sum() > 0.9 * n
    assert np.allclose(le[far], np.where((x[far] < 0)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), atol=1e-6)
