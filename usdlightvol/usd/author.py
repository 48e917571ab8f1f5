"""Author test and bench stages with the schema: small analytic set-ups with known answers.

Stages are Y-up, 1 m per unit unless told; positions and sizes are in stage units.  Meshes are
polygonal (subdivisionScheme none), single-sided unless told, bound to UsdPreviewSurface
materials; volumes are Xforms with LightVolumeAPI applied, scaled to their box size (the unit
cube centred on the origin in local space).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade

from usdlightvol.usd import schema

Vec3 = Sequence[float]


def new_stage(path: str | None = None, mpu: float = 1.0, up: str = "Y") -> Usd.Stage:
    """A new stage (a file at path, else in memory) with metersPerUnit mpu and upAxis up."""
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, up)
    return stage


def material(
    stage: Usd.Stage, path: str, diffuse: Vec3 = (0.5, 0.5, 0.5), emissive: Vec3 | None = None
) -> UsdShade.Material:
    """A UsdPreviewSurface material: diffuse albedo and (optionally) emitted radiance (linear RGB)."""
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive is not None:
        sh.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


def mesh(
    stage: Usd.Stage,
    path: str,
    points: Sequence[Vec3] | np.ndarray,
    faces: Sequence[Sequence[int]],
    mat: UsdShade.Material | None = None,
    double_sided: bool = False,
) -> UsdGeom.Mesh:
    """A polygonal mesh of the given points and faces (vertex indices, counter-clockwise seen
    from the front), bound to mat."""
    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    m.CreateFaceVertexCountsAttr([len(f) for f in faces])
    m.CreateFaceVertexIndicesAttr([int(i) for f in faces for i in f])
    m.CreateDoubleSidedAttr(double_sided)
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # polygonal test geometry, not a subdivision cage
    if mat is not None:
        UsdShade.MaterialBindingAPI.Apply(m.GetPrim()).Bind(mat)
    return m


def cube(
    stage: Usd.Stage,
    path: str,
    centre: Vec3 = (0, 0, 0),
    size: float = 1.0,
    inward: bool = False,
    mat: UsdShade.Material | None = None,
    offset: Vec3 = (0, 0, 0),
) -> UsdGeom.Mesh:
    """Closed axis-aligned cube of edge size at centre + offset; outward normals unless inward
    (a room seen from inside)."""
    h = size / 2.0
    c = np.asarray(centre, float) + np.asarray(offset, float)
    pts = [c + (x, y, z) for z in (-h, h) for y in (-h, h) for x in (-h, h)]
    faces = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    if inward:
        faces = [f[::-1] for f in faces]
    return mesh(stage, path, pts, faces, mat)


def quad(
    stage: Usd.Stage,
    path: str,
    centre: Vec3,
    half: float,
    normal_axis: int = 1,
    up: bool = True,
    mat: UsdShade.Material | None = None,
    double_sided: bool = False,
) -> UsdGeom.Mesh:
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
    return mesh(stage, path, np.array(pts), [face], mat, double_sided)


def volume(
    stage: Usd.Stage,
    path: str,
    centre: Vec3 = (0, 0, 0),
    size: Vec3 = (1, 1, 1),
    resolution: Sequence[int] | None = None,
) -> Usd.Prim:
    """A light volume: an Xform with LightVolumeAPI, its box centred at centre with edges size;
    a fixed resolution (voxels per axis) when given, else the schema's adaptive resolution."""
    xf = UsdGeom.Xform.Define(stage, path)
    api = UsdGeom.XformCommonAPI(xf)
    api.SetTranslate(Gf.Vec3d(*centre))
    api.SetScale(Gf.Vec3f(*size))
    prim = xf.GetPrim()
    prim.AddAppliedSchema(schema.LIGHT_VOLUME_API)
    if resolution is not None:
        prim.CreateAttribute(schema.ADAPTIVE, Sdf.ValueTypeNames.Bool).Set(False)
        prim.CreateAttribute(schema.RESOLUTION, Sdf.ValueTypeNames.Int3).Set(Gf.Vec3i(*resolution))
    return prim


def place(light: UsdGeom.Xformable, translate: Vec3 = (0, 0, 0), rotate: Vec3 = (0, 0, 0)) -> UsdGeom.Xformable:
    """Translate and rotate (XYZ Euler angles, degrees) a light or any xformable."""
    api = UsdGeom.XformCommonAPI(light)
    api.SetTranslate(Gf.Vec3d(*translate))
    api.SetRotate(Gf.Vec3f(*rotate))
    return light
