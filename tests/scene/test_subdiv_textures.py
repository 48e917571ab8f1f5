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


@pytest.mark.parametrize(
    "scheme, level, rule",
    [(None, 1, None), (None, 3, None), ("loop", 2, None), ("catmullClark", 4, None)]
    + [("catmullClark", 2, r) for r in ("all", "none", "cornersOnly", "cornersPlus2", "boundaries")],
)
def test_a_half_and_half_texture_on_a_subdivided_quad_keeps_its_halves(tmp_path, scheme, level, rule):
    st = new_stage()
    mat = textured_material(st, "/W/M", _halves(tmp_path))
    corners = [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)]
    m = _mesh(st, "/W/Floor", corners, [4], [3, 2, 1, 0], [(0, 0), (1, 0), (1, 1), (0, 1)][::-1], mat, scheme)
    if rule is not None:
        m.CreateFaceVaryingLinearInterpolationAttr(rule)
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
    assert any("cornersPlus2" in a for a in scene.approximations) == (rule == "cornersPlus2")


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


def _irregular_grid(n=4, seed=3):
    """An n x n grid of quads in the plane y = 0 with jittered inner vertices."""
    rng = np.random.default_rng(seed)
    g = np.linspace(-1.0, 1.0, n + 1)
    x, z = np.meshgrid(g, g, indexing="xy")
    pts = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    inner = (np.abs(pts[:, 0]) < 1) & (np.abs(pts[:, 2]) < 1)
    pts[inner, 0] += rng.uniform(-0.15, 0.15, inner.sum())
    pts[inner, 2] += rng.uniform(-0.15, 0.15, inner.sum())
    faces = [
        [j * (n + 1) + i, j * (n + 1) + i + 1, (j + 1) * (n + 1) + i + 1, (j + 1) * (n + 1) + i]
        for j in range(n)
        for i in range(n)
    ]
    return pts, np.full(n * n, 4), np.array(faces).reshape(-1)


@pytest.mark.parametrize("scheme", ["catmullClark", "loop"])
@pytest.mark.parametrize("level", [1, 2, 3])
def test_smooth_rules_carry_coordinates_as_the_surface_itself(scheme, level):
    """Face-varying values without seams are refined as the vertices are (OpenSubdiv's
    smooth face-varying rules): coordinates equal to the cage's positions stay equal to the
    refined, limit positions, at every level; linear interpolation within control faces
    ("all") does not."""
    pts, counts, indices = _irregular_grid()
    if scheme == "loop":  # triangles: each quad split in two
        q = indices.reshape(-1, 4)
        indices = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1)
        counts = np.full(len(indices) // 3, 3)
    fv = pts[indices][:, [0, 2]]  # st = (x, z) of the cage
    for rule in ("cornersPlus1", "cornersOnly", "none"):
        c = subdiv.refine(pts, counts, indices, scheme, level, fv=fv, fv_rule=rule)
        assert np.allclose(c.fv, c.points[c.indices][:, [0, 2]], atol=1e-12), rule
    lin = subdiv.refine(pts, counts, indices, scheme, level, fv=fv, fv_rule="all")
    assert np.abs(lin.fv - lin.points[lin.indices][:, [0, 2]]).max() > 1e-3
    # "boundaries": linear along the boundary, so the square's corners keep their coordinates
    # (Loop moves a corner shared by two triangles inward; its values do not follow there)
    b = subdiv.refine(pts, counts, indices, scheme, level, fv=fv, fv_rule="boundaries")
    for corner in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        assert np.any(np.all(np.isclose(b.fv, corner, atol=1e-12), axis=1))


def test_a_seam_splits_the_smoothing_and_cornersplus1_pins_junctions():
    """A 2 x 2 grid whose left and right columns map to separate texture islands (a seam
    down the middle): each side is smoothed on its own, so the values along the seam on each
    side stay on that side's island; the seam's ends, where the islands and the boundary
    meet, and its middle (four faces, two islands) keep their values."""
    pts, counts, indices = _irregular_grid(2)
    fv = pts[indices][:, [0, 2]].copy()
    right = np.repeat(pts[indices.reshape(-1, 4)].mean(axis=1)[:, 0] > 0, 4)
    fv[right, 0] += 10.0  # the right island, shifted far away in u
    for rule in ("cornersPlus1", "all"):
        for level in (1, 2):
            c = subdiv.refine(pts, counts, indices, "catmullClark", level, fv=fv, fv_rule=rule)
            side = np.repeat(c.points[c.indices.reshape(-1, 4)].mean(axis=1)[:, 0] > 0, 4)
            assert np.all(c.fv[side, 0] > 5.0) and np.all(c.fv[~side, 0] < 5.0)  # no value crosses the seam
    c = subdiv.refine(pts, counts, indices, "catmullClark", 2, fv=fv, fv_rule="cornersPlus1")
    ends = np.isclose(c.points[c.indices][:, 0], 0.0) & np.isclose(np.abs(c.points[c.indices][:, 2]), 1.0)
    assert ends.any() and np.allclose(np.sort(np.unique(np.round(c.fv[ends, 0], 9))), [0.0, 10.0])


def test_an_unknown_rule_is_an_error():
    pts, counts, indices = _irregular_grid(1)
    with pytest.raises(ValueError, match="faceVaryingLinearInterpolation"):
        subdiv.refine(pts, counts, indices, "catmullClark", 1, fv=pts[indices][:, :2], fv_rule="smooth")
