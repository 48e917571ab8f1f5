"""Subdivision surfaces: refinement converges to the known Catmull-Clark limit of a cube,
limit positions are exact at every level, creases and corners hold, rays hit the limit."""

import numpy as np
import pytest
from pxr import Gf, UsdGeom

from tests.support.scenes import cube, new_stage, volume
from usdlightvol.scene import subdiv
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.trace import Tracer

P = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], float)
FACES = np.array([[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]])
# Catmull-Clark limit of the cube [-1, 1]^3 worked by hand from the limit mask
# (n^2 v + 4 sum e + sum f) / (n (n + 5)): a corner (n = 3) goes to 0.5 (1, 1, 1); a face centre
# (n = 4 after one step: face point 1, edge points 3/4, vertex points 5/9) to 68/81.
CORNER, FACE_CENTRE = 0.5, 68.0 / 81.0


def _cc(level, **kw):
    return subdiv.refine(P, np.full(6, 4), FACES.reshape(-1), "catmullClark", level, **kw)


def test_refinement_converges_to_the_cube_limit():
    errors = []
    for level in range(1, 6):
        c = _cc(level, to_limit=False)
        errors.append(np.abs(c.points[0] - (-CORNER)).max())
        assert len(c.counts) == 6 * 4**level
    assert all(b < 0.5 * a for a, b in zip(errors, errors[1:]))  # at least halves per level
    assert errors[-1] < 1e-3


def test_limit_positions_are_exact_at_every_level():
    for level in (1, 2, 3):
        c = _cc(level)
        assert np.allclose(c.points[:8], CORNER * P)
        r = np.linalg.norm(c.points, axis=1)
        assert r.min() == pytest.approx(FACE_CENTRE)  # the face centres are nearest
        # every limit point lies between the face-centre and corner distances
        assert r.max() <= np.sqrt(3) * CORNER + 1e-12


def test_infinitely_sharp_edges_keep_the_cube_and_a_corner_stays():
    keys, sharp = subdiv.creases(
        np.array(
            [[0, 1], [2, 3], [0, 2], [1, 3], [4, 5], [6, 7], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
        ).reshape(-1),
        [2] * 12,
        [10.0] * 12,
        8,
    )
    c = subdiv.refine(P, np.full(6, 4), FACES.reshape(-1), "catmullClark", 3, keys, sharp)
    assert np.allclose(np.abs(c.points).max(axis=1), 1.0)  # every point on the cube's surface
    c = _cc(2, corner_indices=[0], corner_sharp=[10.0])
    assert np.allclose(c.points[0], P[0]) and np.allclose(c.points[7], CORNER * P[7])


def test_loop_limit_is_level_independent_and_planar_grids_stay_planar():
    # octahedron: the limit of an original vertex does not depend on how far we refine
    oct_p = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    tris = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    a = subdiv.refine(oct_p, np.full(8, 3), tris.reshape(-1), "loop", 1)
    b = subdiv.refine(oct_p, np.full(8, 3), tris.reshape(-1), "loop", 3)
    assert np.allclose(a.points[:6], b.points[:6])
    assert np.allclose(np.linalg.norm(a.points[:6], axis=1), a.points[0, 0])  # symmetric
    g = np.array([[x, y, 0.0] for y in range(3) for x in range(3)])
    quads = [[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]]
    c = subdiv.refine(g, np.full(4, 4), np.array(quads).reshape(-1), "loop", 2)
    assert np.allclose(c.points[:, 2], 0.0)
    # fan-triangulated, corners 2 and 6 have one incident triangle: edgeAndCorner keeps them
    assert np.allclose(c.points[[2, 6]], g[[2, 6]])


def test_catmull_clark_limit_is_level_independent():
    a, b = _cc(1), _cc(3)
    assert np.allclose(a.points[:8], b.points[:8])


def test_a_subdivided_cube_mesh_is_hit_on_its_limit_surface():
    st = new_stage()
    volume(st, "/V", size=(4, 4, 4), resolution=(16, 16, 16))  # voxel 0.25
    m = cube(st, "/Blob", size=2.0)
    m.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)
    scene = read_scene(st, subdiv_level=3)
    tracer = Tracer(scene.vertices, scene.triangles)
    d = np.array([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0], np.ones(3) / np.sqrt(3)])
    h = tracer.closest(np.zeros((4, 3)) - scene.origin, d)
    assert h.hit.all()
    assert np.allclose(h.t, [FACE_CENTRE] * 3 + [np.sqrt(3) * CORNER], rtol=1e-5)
    assert any("refined to level 3" in a for a in scene.approximations)
    auto = read_scene(st)  # automatic: edges 2 / 2^4 = half a 0.25 voxel
    assert "1 subdivision surface (catmullClark) refined to level 4 and moved to the limit" in auto.approximations
    assert len(auto.triangles) == 6 * 4**4 * 2


def test_auto_level_from_the_voxel_size_and_face_budget():
    idx = FACES.reshape(-1)
    assert subdiv.auto_level(P, np.full(6, 4), idx, 2.5, 10**9) == 0  # edges 2 already finer
    assert subdiv.auto_level(P, np.full(6, 4), idx, 0.5, 10**9) == 2  # 2 / 2^2 = 0.5
    assert subdiv.auto_level(P, np.full(6, 4), idx, 0.01, 10**9) == 4  # capped
    assert subdiv.auto_level(P, np.full(6, 4), idx, 0.01, 24 * 16) == 3  # 24 * 4^2 faces at level 3
    assert subdiv.auto_level(P, np.full(6, 4), idx, 0.01, 20) == 0  # even level 1 (24) is over


def test_semi_sharp_edge_blends_smooth_and_sharp_edge_points():
    """Sharpness 0.5 on one edge: its edge point is half way between the smooth rule's and the midpoint."""
    keys, sharp = subdiv.creases([0, 1], [2], [0.5], 8)
    smooth = _cc(1, to_limit=False).points
    semi = subdiv.refine(P, np.full(6, 4), FACES.reshape(-1), "catmullClark", 1, keys, sharp, to_limit=False).points
    moved = np.nonzero(np.abs(semi - smooth).max(axis=1) > 1e-12)[0]
    mid = 0.5 * (P[0] + P[1])
    e = list(moved)  # only the edge point (one sharp edge: smooth vertices)
    assert len(e) == 1
    assert np.allclose(semi[e[0]], 0.5 * (smooth[e[0]] + mid))


def test_authored_creases_corners_and_loop_through_read_scene():
    st = new_stage()
    volume(st, "/V", size=(4, 4, 4), resolution=(8, 8, 8))
    m = cube(st, "/Sharp", size=2.0)
    m.GetSubdivisionSchemeAttr().Set(UsdGeom.Tokens.catmullClark)
    edges = [[0, 1], [2, 3], [0, 2], [1, 3], [4, 5], [6, 7], [4, 6], [5, 7], [0, 4], [1, 5], [2, 6], [3, 7]]
    m.CreateCreaseIndicesAttr([i for e in edges for i in e])
    m.CreateCreaseLengthsAttr([2] * 12)
    m.CreateCreaseSharpnessesAttr([10.0] * 12)
    scene = read_scene(st, subdiv_level=2)
    v = scene.vertices + scene.origin
    assert np.allclose(np.abs(v).max(axis=1), 1.0) and len(scene.triangles) == 6 * 16 * 2
    oct_p = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    tris = [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    st2 = new_stage()
    volume(st2, "/V", size=(4, 4, 4), resolution=(8, 8, 8))
    o = UsdGeom.Mesh.Define(st2, "/Oct")
    o.CreatePointsAttr([Gf.Vec3f(*p) for p in oct_p])
    o.CreateFaceVertexCountsAttr([3] * 8)
    o.CreateFaceVertexIndicesAttr([i for t in tris for i in t])
    o.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.loop)
    o.CreateCornerIndicesAttr([4])
    o.CreateCornerSharpnessesAttr([10.0])
    s2 = read_scene(st2, subdiv_level=2)
    assert "1 subdivision surface (loop) refined to level 2 and moved to the limit" in s2.approximations
    p2 = s2.vertices + s2.origin
    assert len(s2.triangles) == 8 * 16
    assert np.isclose(p2[:, 2].max(), 1.0)  # the corner at +z stays
    assert p2[:, 0].max() < 0.99  # smooth vertices move inward
