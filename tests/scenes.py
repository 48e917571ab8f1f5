"""Small stages built by the tests (and benchmarks): analytic set-ups with known answers."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

import usdlightvol  # noqa: F401  (registers the schema)
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer


def new_stage(path: str | None = None, mpu: float = 1.0, up: str = "Y") -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    return stage


def material(stage, path, diffuse=(0.5, 0.5, 0.5), emissive=None):
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive is not None:
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def mesh(stage, path, points, faces, mat=None, double_sided=False):
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([int(i) for f in faces for i in f])
    m.CreateDoubleSidedAttr(double_sided)
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # polygonal test geometry, not a subdivision cage
    if mat is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    return m


def cube(stage, path, centre=(0, 0, 0), size=1.0, inward=False, mat=None, offset=(0, 0, 0)):
    """Closed axis-aligned cube; outward normals unless inward."""
    h = size / 2.0
    c = np.asarray(centre, float) + np.asarray(offset, float)
    pts = [c + (x, y, z) for z in (-h, h) for y in (-h, h) for x in (-h, h)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    if inward:
        faces = [f[::-1] for f in faces]
    return mesh(stage, path, pts, faces, mat)


def quad(stage, path, centre, half, normal_axis=1, up=True, mat=None, double_sided=False):
    """Axis-aligned square of half-size `half` facing +axis (or -axis when up is False)."""
    a, b = [i for i in range(3) if i != normal_axis]
    pts = []
    for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        p = np.array(centre, float)
        p[a] += s * half
        p[b] += t * half
        pts.append(p)
    face = [0, 1, 2, 3]
    n = np.cross(pts[1] - pts[0], pts[2] - pts[0])
    if (n[normal_axis] > 0) != up:
        face = face[::-1]
    return mesh(stage, path, pts, [face], mat, double_sided)


def volume(stage, path, centre=(0, 0, 0), size=(1, 1, 1), resolution=None):
    xf = UsdGeom.Xform.Define(stage, path)
    api = UsdGeom.XformCommonAPI(xf)
    api.SetTranslate(Gf.Vec3d(*centre))
    api.SetScale(Gf.Vec3f(*size))
    prim = xf.GetPrim()
    prim.AddAppliedSchema("LightVolumeAPI")
    if resolution is not None:
        prim.CreateAttribute("lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).Set(False)
        prim.CreateAttribute("lightVolume:resolution", Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(*resolution))
    return prim


def place(light, translate=(0, 0, 0), rotate=(0, 0, 0)):
    api = UsdGeom.XformCommonAPI(light)
    api.SetTranslate(Gf.Vec3d(*translate))
    api.SetRotate(Gf.Vec3f(*rotate))
    return light


def probe_sh(stage, points, samples=1024, seed=1, receiver="/probe", max_depth=None, **techniques):
    """Bake SH at world points directly (no files): (L0 (N,3), L1 (N,3,3), result);
    techniques: ProbeIntegrator's switches (mis, nee_alone, spherical_rect_min_solid_angle)."""
    scene = read_scene(stage)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    integ = ProbeIntegrator(scene, tracer, samples, seed, max_depth=max_depth, **techniques)
    res = integ.run(np.asarray(points, float) - scene.origin, receiver)
    return res.L0, res.L1, res
