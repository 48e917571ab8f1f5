"""Implicit gprims: tessellated closed and outward, within the chord error of the voxel size,
and triangulated once for every instance."""

import numpy as np
import pytest
from pxr import Gf, UsdGeom

from tests.support.scenes import new_stage, volume
from usdlightvol.scene import scene as scene_mod
from usdlightvol.scene import shapes
from usdlightvol.scene.scene import CHORD_FRACTION, read_scene
from usdlightvol.transport.trace import Tracer


def _volume_and_area(scene):
    v = scene.vertices[scene.triangles]
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    vol = np.einsum("ij,ij->i", v[:, 0], cross).sum() / 6.0
    return vol, 0.5 * np.linalg.norm(cross, axis=1).sum()


@pytest.mark.parametrize(
    "kind,attrs,expect",
    [
        ("Sphere", {"radius": 0.7}, lambda d: 4 / 3 * np.pi * (0.7 - d) ** 3),
        ("Cube", {"size": 1.5}, lambda d: 1.5**3),
        ("Cylinder", {"radius": 0.5, "height": 2.0}, lambda d: np.pi * (0.5 - d) ** 2 * 2.0),
        ("Cone", {"radius": 0.5, "height": 1.2}, lambda d: np.pi * (0.5 - d) ** 2 * 1.2 / 3),
        (
            "Capsule",
            {"radius": 0.3, "height": 1.0},
            lambda d: np.pi * (0.3 - d) ** 2 * 1.0 + 4 / 3 * np.pi * (0.3 - d) ** 3,
        ),
    ],
)
def test_closed_shapes_enclose_their_analytic_volume_facing_out(kind, attrs, expect):
    """Vertices lie on the surface and facets within twice the chord error inside it (the
    error bounds both directions of a quad), so the volume lies between the analytic volumes
    of the shape and of the shape shrunk by 2 tol."""
    st = new_stage()
    volume(st, "/V", size=(3, 3, 3), resolution=(30, 30, 30))  # 0.1 voxels
    prim = st.DefinePrim("/S", kind)
    for k, v in attrs.items():
        prim.GetAttribute(k).Set(v)
    vol, _ = _volume_and_area(read_scene(st))
    tol = CHORD_FRACTION * 0.1
    assert vol > 0  # counter-clockwise from outside
    assert expect(2 * tol) * (1 - 1e-9) <= vol <= expect(0.0) * (1 + 1e-9)


def test_axis_and_plane():
    st = new_stage()
    volume(st, "/V", size=(3, 3, 3), resolution=(10, 10, 10))
    c = UsdGeom.Cylinder.Define(st, "/C")
    c.CreateAxisAttr("X"), c.CreateHeightAttr(2.5), c.CreateRadiusAttr(0.2)
    s = read_scene(st)
    ext = (s.vertices + s.origin).max(0) - (s.vertices + s.origin).min(0)
    assert ext == pytest.approx([2.5, 0.4, 0.4], rel=1e-6)
    st2 = new_stage()
    volume(st2, "/V", size=(3, 3, 3), resolution=(10, 10, 10))
    p = UsdGeom.Plane.Define(st2, "/P")
    p.CreateAxisAttr("Y"), p.CreateWidthAttr(2.0), p.CreateLengthAttr(1.0)
    s = read_scene(st2)
    assert _volume_and_area(s)[1] == pytest.approx(2.0)
    assert np.allclose(s.normals(), [0, 1, 0]) and s.double_sided.all()  # Plane's doubleSided fallback


def test_implicit_sphere_shadow_matches_the_analytic_disc():
    """Rays straight up from a grid under a sphere of radius r: blocked exactly inside the
    disc of radius r, up to the tessellation's chord error (CHORD_FRACTION of a voxel)."""
    st = new_stage()
    volume(st, "/V", size=(2, 2, 2), resolution=(8, 8, 8))  # voxel 0.25
    sp = UsdGeom.Sphere.Define(st, "/Ball")
    sp.CreateRadiusAttr(0.6)
    UsdGeom.XformCommonAPI(sp).SetTranslate(Gf.Vec3d(0.3, 0.0, -0.2))
    scene = read_scene(st)
    tol = CHORD_FRACTION * 0.25
    tracer = Tracer(scene.vertices, scene.triangles)
    g = np.linspace(-1.0, 1.0, 201)
    x, z = np.meshgrid(g + 0.3, g - 0.2)
    o = np.stack([x.ravel(), np.full(x.size, -3.0), z.ravel()], axis=1) - scene.origin
    d = np.tile([0.0, 1.0, 0.0], (len(o), 1))
    blocked = tracer.occluded(o, d, np.full(len(o), 10.0))
    dist = np.hypot(x.ravel() - 0.3, z.ravel() + 0.2)
    assert blocked[dist < 0.6 - tol].all()
    assert not blocked[dist > 0.6 + 1e-6].any()
    assert blocked[dist < 0.6 - tol].any() and (dist < 0.6 - tol).sum() > 0.9 * (dist < 0.6).sum()


def test_point_instancer_prototype_triangulated_once(monkeypatch):
    st = new_stage()
    volume(st, "/V", size=(20, 2, 2), resolution=(20, 2, 2))
    inst = UsdGeom.PointInstancer.Define(st, "/I")
    UsdGeom.Sphere.Define(st, "/I/Protos/Ball").CreateRadiusAttr(0.3)
    inst.CreatePrototypesRel().AddTarget("/I/Protos/Ball")
    n = 40
    inst.CreatePositionsAttr([Gf.Vec3f(-9.5 + 0.45 * i, 0, 0) for i in range(n)])
    inst.CreateProtoIndicesAttr([0] * n)
    calls = []
    real = shapes.tessellate
    monkeypatch.setattr(scene_mod.shapes, "tessellate", lambda *a: calls.append(a) or real(*a))
    scene = read_scene(st)
    assert len(calls) == 1
    per = len(scene.triangles) // n
    assert len(scene.triangles) == n * per and len(scene.prim_paths) == n
    centres = np.array(
        [(scene.vertices + scene.origin)[scene.triangles[scene.prim_of == k]].reshape(-1, 3).mean(0) for k in range(n)]
    )
    assert np.allclose(centres[:, 0], -9.5 + 0.45 * np.arange(n), atol=1e-6)


def test_instanceable_prims_share_one_triangulation(monkeypatch):
    st = new_stage()
    volume(st, "/V", size=(4, 2, 2), resolution=(4, 2, 2))
    UsdGeom.Sphere.Define(st, "/Proto/Ball").CreateRadiusAttr(0.2)
    st.GetPrimAtPath("/Proto").SetSpecifier(__import__("pxr").Sdf.SpecifierClass)
    for i in range(3):
        p = st.DefinePrim(f"/Inst{i}", "Xform")
        p.GetInherits().AddInherit("/Proto")
        p.SetInstanceable(True)
        UsdGeom.XformCommonAPI(p).SetTranslate(Gf.Vec3d(i - 1.0, 0, 0))
    calls = []
    real = shapes.tessellate
    monkeypatch.setattr(scene_mod.shapes, "tessellate", lambda *a: calls.append(a) or real(*a))
    scene = read_scene(st)
    assert len(calls) == 1 and len(scene.prim_paths) == 3
    assert sorted(scene.prim_paths) == ["/Inst0/Ball", "/Inst1/Ball", "/Inst2/Ball"]
