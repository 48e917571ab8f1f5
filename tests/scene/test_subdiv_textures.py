"""Texture coordinates carried through subdivision (issue 24, item 1): a mesh with no
subdivisionScheme authored is a catmullClark surface, and once refined its texture must still
follow its coordinates, not read one colour per control face (before: a half-red, half-green
floor read red all over)."""

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdShade, Vt

from tests.support.scenes import new_stage, textured_material, write_image
from usdlightvol.scene import subdiv
from usdlightvol.scene.scene import read_scene

RED, GREEN = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)


def _halves(tmp_path):
    """An 8 x 8 texture: red for u < 0.5, green above."""
    img = np.zeros((8, 8, 3), np.float32)
    img[:, :4] = RED
    img[:, 4:] = GREEN
    write_image(tmp_path / "halves.exr", img)
    return str(tmp_path / "halves.exr")


def _mesh(st, path, points, counts, indices, uvs, mat, scheme=None):
    m = UsdGeom.Mesh.Define(st, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    m.CreateFaceVertexCountsAttr(list(counts))
    m.CreateFaceVertexIndicesAttr(list(indices))
    if scheme is not None:
        m.CreateSubdivisionSchemeAttr(scheme)
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray([Gf.Vec2f(*map(float, t)) for t in uvs]))
    UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    return m


def _centroid_albedo(scene):
    """(T, 3) positions and (T, 3) albedo of every triangle at its centroid."""
    tri = np.arange(len(scene.triangles))
    third = np.full(len(tri), 1.0 / 3.0)
    centre = scene.vertices[scene.triangles].mean(axis=1)
    return centre, scene.albedo_at(tri, third, third)


@pytest.mark.parametrize("scheme, level", [(None, 1), (None, 3), ("loop", 2), ("catmullClark", 4)])
def test_a_half_and_half_texture_on_a_subdivided_quad_keeps_its_halves(tmp_path, scheme, level):
    st = new_stage()
    mat = textured_material(st, "/W/M", _halves(tmp_path))
    corners = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
    _mesh(st, "/W/Floor", corners, [4], [3, 2, 1, 0], [(0, 0), (1, 0), (1, 1), (0, 1)][::-1], mat, scheme)
    scene = read_scene(st, subdiv_level=level)
    centre, albedo = _centroid_albedo(scene)
    x = centre[:, 0] + scene.origin[0]
    assert len(scene.triangles) >= 8  # refined
    z = centre[:, 2] + scene.origin[2]
    inner = np.abs(z) < 0.8  # away from the texture's edges, where "black outside" blends in
    left, right = inner & (x < -0.2) & (x > -0.8), inner & (x > 0.2) & (x < 0.8)
    assert left.sum() > 2 and right.sum() > 2
    # u = (x + 1) / 2 on the cage, and linearly within it: red on the left, green on the right
    assert np.allclose(albedo[left], RED, atol=0.02) and np.allclose(albedo[right], GREEN, atol=0.02)
    assert any("interpolated linearly" in a for a in scene.approximations)


def test_a_subdivided_cube_with_face_varying_seams_keeps_each_faces_coordinates(tmp_path):
    """Each face of a catmullClark cube maps the whole texture (a seam on every edge): every
    face reads red on its u < 0.5 side and green on the other, at every level."""
    st = new_stage()
    mat = textured_material(st, "/W/M", _halves(tmp_path))
    pts = [(x, y, z) for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    uvs = [(0, 0), (0, 1), (1, 1), (1, 0)] * 6  # per face-vertex: seams everywhere
    _mesh(st, "/W/Cube", pts, [4] * 6, [i for f in faces for i in f], uvs, mat)
    for level in (1, 2):
        scene = read_scene(st, subdiv_level=level)
        _, albedo = _centroid_albedo(scene)
        red = np.all(np.isclose(albedo, RED, atol=0.02), axis=1)
        green = np.all(np.isclose(albedo, GREEN, atol=0.02), axis=1)
        assert red.sum() + green.sum() >= 0.9 * len(albedo)  # (triangles astride u = 0.5 read a blend)
        assert abs(red.mean() - green.mean()) < 0.15, (red.mean(), green.mean())  # half each


def test_face_varying_values_refine_linearly_within_each_face():
    """subdiv.refine carries fv: an affine function of position on a flat grid stays that
    function of each refined vertex's cage-linear position (new vertices, edge and face points)."""
    pts = np.array([(x, 0.0, z) for z in range(3) for x in range(3)], float)
    quads = [[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]]
    idx = np.array(quads).reshape(-1)
    fv = np.stack([pts[idx, 0] * 0.5, pts[idx, 2] * 0.25 + 1.0], axis=1)
    for scheme in ("catmullClark", "loop"):
        cage = subdiv.refine(pts, [4] * 4, idx, scheme, 2, to_limit=False, fv=fv)
        assert cage.fv.shape == (len(cage.indices), 2)
        # interior vertices of a flat regular grid stay where linear interpolation puts them
        p = cage.points[cage.indices]
        inner = (p[:, 0] > 0.6) & (p[:, 0] < 1.4) & (p[:, 2] > 0.6) & (p[:, 2] < 1.4)
        np.testing.assert_allclose(
            cage.fv[inner], np.stack([p[inner, 0] * 0.5, p[inner, 2] * 0.25 + 1.0], 1), atol=1e-9
        )
