"""Independent Mitsuba 3 reference for baked L1 spherical-harmonic lighting.

Run with the dedicated venv made by ``bench/setup_mitsuba.sh``::

    bench/.venv-mitsuba/bin/python bench/mitsuba_ref.py STAGE.usda \\
        --points points.npy --spp 65536 --out ref.npz
    bench/.venv-mitsuba/bin/python bench/mitsuba_ref.py STAGE.usda \\
        --volume-centres /Cornell/LightVolume --spp 65536 --out ref.npz

This module deliberately does NOT import ``usdlightvol``: it reads the stage
with ``pxr`` (usd-core) itself and lets Mitsuba 3 (variant ``llvm_ad_rgb``) do
all light transport, so that it can serve as a check of the baker.

Quantity
--------
For a point p and incident radiance L(w) over the whole sphere, per RGB
channel::

    L0 = 1/(4 pi) * integral L(w) dw          (mean radiance)
    L1 = 1/(2 pi) * integral L(w) w dw        (world-axis 3-vector)

(so E(n)/pi ~= L0 + dot(L1, n) for the cosine-convolved L1 reconstruction).
With directions w of solid-angle pdf p and X = L(w) / (4 pi p):
``L0 = E[X]``, ``L1 = 2 E[X w]`` (uniform sphere directions: X = L).  All
sums (X, X w and their squares, for the standard errors) are accumulated per
point in float64 in numpy; no Mitsuba film is used.  Radiance along a ray is
Mitsuba's ``path`` integrator (``max_depth=-1``, Russian roulette from the
default ``rr_depth``=5, ``hide_emitters=False``) called as
``integrator.sample(scene, sampler, ray)`` on batches of ~1M rays
(``independent`` sampler re-seeded per batch).  Two estimators, same
expectation (checked against each other by bench/mitsuba_selfcheck.py):

* ``method='brute'``: iid uniform sphere directions from the point, each
  traced by ``path.sample`` in the full scene (lights seen through their null
  BSDF, see below).  Simple but noisy for small bright lights.
* ``method='split'`` (default): because lights do not occlude, incident
  radiance = (sum of the direct emission of every light whose emitting side
  is visible through the GEOMETRY along w) + (radiance leaving the first
  geometry hit along w, or the DomeLight if there is none).  The second term
  uses iid uniform directions: Mitsuba (``ray_intersect_preliminary`` in a
  geometry-only scene) finds the first hit, and ``path.sample`` is started a
  hair (1e-4 of the distance) before it in the full scene, so that lights on
  the primary segment are not counted here.  The first term is integrated by
  light sampling with Mitsuba shadow rays in the geometry-only scene:
  RectLight uniformly in solid angle (spherical rectangle sampling, Urena et
  al. 2013), DiskLight the same over its bounding square with rejection,
  SphereLight uniformly in its cone, CylinderLight (and sheared rect/disk) by
  area.  Direct light from lights is then nearly noise-free; what remains is
  the path-traced indirect part.
Scene conversion (USD -> Mitsuba)
---------------------------------
* Geometry: every visible ``UsdGeom.Mesh`` with purpose default/render, world
  transform from ``UsdGeom.XformCache`` at the default time code, polygons
  fan-triangulated (holeIndices dropped), ``orientation = leftHanded`` flips
  the winding, and so does a world transform with negative determinant (so
  that the front side follows the transformed normal, as in Hydra).
  Subdivision surfaces are used as their control cage.  Prims with the applied
  schema ``LightVolumeAPI`` are skipped (checked by name in the applied schemas
  and the raw ``apiSchemas`` metadata, so the schema plugin need not be
  registered).  Other gprims (Cube, Sphere, ...) are ignored with a warning.
* Materials: the bound UsdPreviewSurface's ``inputs:diffuseColor`` becomes a
  Mitsuba ``diffuse`` reflectance and ``inputs:emissiveColor`` an ``area``
  emitter of that radiance.  Texture connections are not followed (the
  input's own value or the UsdPreviewSurface default is used, with a warning).
  Without a material: ``primvars:displayColor`` (its mean if it has several
  values), else 0.18 grey.  Meshes are single-sided (Mitsuba's ``diffuse`` is
  black from behind) unless ``doubleSided`` is true, which wraps the BSDF in
  ``twosided``.  Emission is always one-sided (front side only).
* UsdLux lights, radiance ``L = intensity * 2**exposure * color
  (* BlackbodyTemperatureAsRgb(T))``, divided by the world surface area when
  ``inputs:normalize`` is true:
  RectLight -> ``rectangle`` (width x height in local XY, emitting along local
  -Z); DiskLight -> ``disk`` (radius, emitting along -Z); SphereLight ->
  ``sphere`` (radius, uniform world scale assumed); CylinderLight ->
  ``cylinder`` along local X (no caps); DomeLight -> ``constant`` environment
  (texture ignored with a warning; normalize ignored); DistantLight ->
  ``directional`` with irradiance ``L * pi * sin^2(angle/2)`` (normalize divides
  L by ``pi * sin^2(angle/2)``).  The distant light is a DELTA approximation
  (exact for angle -> 0; the courtyard sun has 0.53 deg): Mitsuba handles its
  indirect contribution through next-event estimation, and its direct
  contribution to the point itself, which no sampled direction can hit, is
  added analytically: L0 += E V/(4 pi), L1 += E V w_sun/(2 pi), with the
  visibility V traced by Mitsuba (``ray_test``) in a geometry-only scene.
* Lights are NOT geometry: they neither occlude nor reflect, but a ray that
  reaches a light's emitting side sees its radiance L.  Mitsuba attaches area
  emitters to shapes, which normally block rays, so every light shape gets a
  ``null`` BSDF.  The ``path`` integrator samples a null BSDF as a forward
  Dirac delta with weight 1 (the ray continues unchanged, depth+1, no NEE at
  that vertex, the next emitter hit gets MIS weight 1), and adds the emitter's
  radiance where the ray crosses its front side.  Unbiasedness for non-delta
  emitters: next-event shadow rays DO treat a null shape as an occluder, but
  for exactly those directions the BSDF-sampled path through the null shape
  carries the full (MIS weight 1) contribution, so the sum is still correct.
  Remaining bias: a DELTA light (DistantLight) seen from a surface only through
  a light shape is lost (NEE is blocked and BSDF sampling cannot hit a delta).
  Mitsuba detail: ``path`` returns 0 for a ray that met only null-BSDF
  surfaces and then escaped, unless the scene has an environment emitter
  (its ``valid_ray`` mask); with no DomeLight a black ``constant`` emitter
  with sampling_weight 0 is therefore added (changes no estimate).
  ``light_bsdf='black'`` instead makes light shapes opaque black absorbers
  (Mitsuba's usual behaviour), to measure the difference: in the Cornell box
  (brute method, paired same-seed runs at 27 points) opaque light shapes
  lower L0 by 0.83% / 0.74% / 0.62% (R/G/B) on average, -0.80..-0.87% in R
  at every point (the ceiling patch behind the light is no longer seen
  through the light, nor does it take part in interreflection).
* Ignored: light linking, shadow/specular/diffuse multipliers, light filters,
  shaping (cone/focus/IES), textures, MeshLightAPI, metallic/specular/opacity.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from pxr import Usd, UsdGeom, UsdLux, UsdShade

HERE = Path(__file__).resolve().parent
LIGHT_VOLUME_API = "LightVolumeAPI"
DEFAULT_GREY = (0.18, 0.18, 0.18)


# ----------------------------------------------------------------------------
# USD reading (pxr + numpy only)
# ----------------------------------------------------------------------------


def world_matrix(xf_cache: UsdGeom.XformCache, prim: Usd.Prim) -> np.ndarray:
    """World transform of ``prim`` as a 4x4 float64 array in USD's row-vector
    convention (p_world = [x, y, z, 1] @ M)."""
    return np.array(xf_cache.GetLocalToWorldTransform(prim), dtype=np.float64).reshape(4, 4)


def transform_points(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Apply a row-vector 4x4 transform to (n, 3) points."""
    P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
    return P @ M[:3, :3] + M[3, :3]


def has_light_volume_api(prim: Usd.Prim) -> bool:
    """True if ``LightVolumeAPI`` is applied, whether or not its schema plugin
    is registered in this process."""
    if LIGHT_VOLUME_API in prim.GetAppliedSchemas():
        return True
    op = prim.GetMetadata("apiSchemas")
    if op is not None:
        items = []
        for getter in ("GetAddedOrExplicitItems", "prependedItems", "appendedItems", "explicitItems"):
            v = getattr(op, getter, None)
            if v is None:
                continue
            items += list(v() if callable(v) else v)
        if LIGHT_VOLUME_API in items:
            return True
    return False


def is_renderable(prim: Usd.Prim) -> bool:
    """Visible (computed visibility) and of purpose default or render."""
    img = UsdGeom.Imageable(prim)
    if not img:
        return True
    if img.ComputeVisibility(Usd.TimeCode.Default()) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def fan_triangulate(counts, indices, holes=(), flip=False) -> np.ndarray:
    """Fan-triangulate polygons (v0, vk, vk+1); ``flip`` reverses the winding.
    Faces listed in ``holes`` and degenerate faces (<3 vertices) are dropped."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    holes = set(int(h) for h in holes)
    tris = []
    start = 0
    for f, n in enumerate(counts):
        n = int(n)
        if n >= 3 and f not in holes:
            poly = indices[start : start + n]
            for k in range(1, n - 1):
                tris.append((poly[0], poly[k + 1], poly[k]) if flip else (poly[0], poly[k], poly[k + 1]))
        start += n
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def input_value(shader: UsdShade.Shader, name: str):
    """Value of a shader input, following connections to material interface
    inputs; ``None`` if unauthored. Texture connections are not evaluated
    (warning, the input's own authored value is used if any)."""
    inp = shader.GetInput(name)
    if not inp:
        return None
    for attr in inp.GetValueProducingAttributes():
        if UsdShade.Input.IsInput(attr):
            v = attr.Get()
            if v is not None:
                return v
        else:
            warnings.warn(
                f"{shader.GetPath()}.inputs:{name} is connected to {attr.GetPath()}; "
                "textures are not evaluated, using the input's own value/default"
            )
    return inp.GetAttr().Get()


@dataclass
class Surface:
    """A Mitsuba-ready surface description."""

    diffuse: tuple
    emissive: tuple | None
    source: str


def surface_for(prim: Usd.Prim) -> Surface:
    """UsdPreviewSurface diffuse/emissive of the bound material, else
    displayColor, else 0.18 grey."""
    mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    if mat:
        shader = mat.ComputeSurfaceSource()[0]
        if shader:
            sid = shader.GetIdAttr().Get()
            if sid != "UsdPreviewSurface":
                warnings.warn(f"{shader.GetPath()}: shader id {sid!r} read as UsdPreviewSurface")
            d = input_value(shader, "diffuseColor")
            e = input_value(shader, "emissiveColor")
            d = tuple(float(x) for x in d) if d is not None else DEFAULT_GREY
            e = tuple(float(x) for x in e) if e is not None else None
            if e is not None and max(e) <= 0.0:
                e = None
            return Surface(d, e, str(mat.GetPath()))
        warnings.warn(f"{mat.GetPath()} has no surface shader; using displayColor/grey")
    pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    if pv and pv.HasValue():
        vals = np.asarray(pv.ComputeFlattened(), dtype=np.float64).reshape(-1, 3)
        if len(vals):
            if len(vals) > 1 and np.ptp(vals, axis=0).max() > 0:
                warnings.warn(f"{prim.GetPath()}: varying displayColor averaged")
            return Surface(tuple(vals.mean(axis=0)), None, "displayColor")
    return Surface(DEFAULT_GREY, None, "default grey")


@dataclass
class MeshDesc:
    """World-space triangle mesh with its surface."""

    path: str
    V: np.ndarray
    F: np.ndarray
    surface: Surface
    double_sided: bool


def mesh_desc(mesh: UsdGeom.Mesh, M: np.ndarray) -> MeshDesc | None:
    """World-space triangles of a UsdGeom.Mesh (None if empty)."""
    tc = Usd.TimeCode.Default()
    pts = mesh.GetPointsAttr().Get(tc)
    counts = mesh.GetFaceVertexCountsAttr().Get(tc)
    idx = mesh.GetFaceVertexIndicesAttr().Get(tc)
    if not pts or not counts or not idx:
        return None
    holes = mesh.GetHoleIndicesAttr().Get(tc) or ()
    flip = mesh.GetOrientationAttr().Get(tc) == UsdGeom.Tokens.leftHanded
    if np.linalg.det(M[:3, :3]) < 0:
        flip = not flip
    F = fan_triangulate(counts, idx, holes, flip)
    if len(F) == 0:
        return None
    V = transform_points(M, np.asarray(pts, dtype=np.float64))
    ds = bool(mesh.GetDoubleSidedAttr().Get(tc))
    return MeshDesc(str(mesh.GetPath()), V, F, surface_for(mesh.GetPrim()), ds)


def light_radiance(prim: Usd.Prim) -> np.ndarray:
    """Un-normalised UsdLux radiance intensity * 2**exposure * color
    (* blackbody RGB)."""
    api = UsdLux.LightAPI(prim)
    tc = Usd.TimeCode.Default()
    intensity = float(api.GetIntensityAttr().Get(tc))
    exposure = float(api.GetExposureAttr().Get(tc))
    color = np.array(api.GetColorAttr().Get(tc), dtype=np.float64)
    L = intensity * 2.0**exposure * color
    if api.GetEnableColorTemperatureAttr().Get(tc):
        L = L * np.array(
            UsdLux.BlackbodyTemperatureAsRgb(float(api.GetColorTemperatureAttr().Get(tc))), dtype=np.float64
        )
    return L


def light_normalize(prim: Usd.Prim) -> bool:
    """inputs:normalize of a light."""
    return bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(Usd.TimeCode.Default()))


def column_transform(M_row: np.ndarray) -> np.ndarray:
    """USD row-vector matrix -> column-vector matrix (Mitsuba convention)."""
    return np.ascontiguousarray(M_row.T)


def _rot_x_180() -> np.ndarray:
    """Column-vector rotation by 180 degrees about X: +Z -> -Z, +Y -> -Y."""
    return np.diag([1.0, -1.0, -1.0, 1.0])


def emitting_normal(to_world: np.ndarray) -> np.ndarray:
    """World normal of Mitsuba's canonical +Z-facing rectangle/disk under the
    column-vector ``to_world`` (inverse transpose, as Mitsuba does)."""
    n = np.linalg.inv(to_world[:3, :3]).T @ np.array([0.0, 0.0, 1.0])
    return n / np.linalg.norm(n)


@dataclass
class LightDesc:
    """A UsdLux light reduced to what Mitsuba needs.

    kind: 'rect', 'disk', 'sphere', 'cylinder' (area, ``to_world`` column
    matrix for Mitsuba's canonical shape or centre/radius), 'dome' (constant)
    or 'distant' (``direction`` of propagation, ``irradiance``)."""

    path: str
    kind: str
    radiance: np.ndarray
    to_world: np.ndarray | None = None
    centre: np.ndarray | None = None
    radius: float = 0.0
    direction: np.ndarray | None = None
    irradiance: np.ndarray | None = None
    area: float = 0.0
    extra: dict = field(default_factory=dict)


def light_desc(prim: Usd.Prim, M: np.ndarray) -> LightDesc | None:
    """Convert one UsdLux light (None for unsupported types, with a warning)."""
    tc = Usd.TimeCode.Default()
    path = str(prim.GetPath())
    L = light_radiance(prim)
    norm = light_normalize(prim)
    A = M[:3, :3]  # rows = world images of the local axes
    C = column_transform(M)
    if prim.IsA(UsdLux.RectLight):
        lt = UsdLux.RectLight(prim)
        w, h = float(lt.GetWidthAttr().Get(tc)), float(lt.GetHeightAttr().Get(tc))
        if lt.GetTextureFileAttr().Get(tc):
            warnings.warn(f"{path}: texture ignored")
        area = float(np.linalg.norm(np.cross(A[0] * w, A[1] * h)))
        to_world = C @ np.diag([w / 2, h / 2, 1.0, 1.0]) @ _rot_x_180()
        return LightDesc(
            path,
            "rect",
            L / area if norm else L,
            to_world=to_world,
            area=area,
            extra={"normal": emitting_normal(to_world)},
        )
    if prim.IsA(UsdLux.DiskLight):
        r = float(UsdLux.DiskLight(prim).GetRadiusAttr().Get(tc))
        area = float(math.pi * r * r * np.linalg.norm(np.cross(A[0], A[1])))
        to_world = C @ np.diag([r, r, 1.0, 1.0]) @ _rot_x_180()
        return LightDesc(
            path,
            "disk",
            L / area if norm else L,
            to_world=to_world,
            area=area,
            extra={"normal": emitting_normal(to_world)},
        )
    if prim.IsA(UsdLux.SphereLight):
        lt = UsdLux.SphereLight(prim)
        r = float(lt.GetRadiusAttr().Get(tc))
        s = np.linalg.norm(A, axis=1)
        if np.ptp(s) > 1e-6 * s.max():
            warnings.warn(f"{path}: non-uniform scale on SphereLight, using the mean scale")
        if lt.GetTreatAsPointAttr().Get(tc):
            warnings.warn(f"{path}: treatAsPoint ignored")
        rw = r * float(s.mean())
        area = 4 * math.pi * rw * rw
        return LightDesc(path, "sphere", L / area if norm else L, centre=M[3, :3].copy(), radius=rw, area=area)
    if prim.IsA(UsdLux.CylinderLight):
        lt = UsdLux.CylinderLight(prim)
        r, length = float(lt.GetRadiusAttr().Get(tc)), float(lt.GetLengthAttr().Get(tc))
        s = np.linalg.norm(A, axis=1)
        rw = r * float(s[1:].mean())
        if abs(s[1] - s[2]) > 1e-6 * s.max():
            warnings.warn(f"{path}: non-uniform cross-section scale on CylinderLight, using the mean")
        ends = transform_points(M, np.array([[-length / 2, 0, 0], [length / 2, 0, 0]]))
        area = float(2 * math.pi * rw * np.linalg.norm(ends[1] - ends[0]))
        return LightDesc(
            path, "cylinder", L / area if norm else L, radius=rw, area=area, extra={"p0": ends[0], "p1": ends[1]}
        )
    if prim.IsA(UsdLux.DomeLight):
        if UsdLux.DomeLight(prim).GetTextureFileAttr().Get(tc):
            warnings.warn(f"{path}: DomeLight texture ignored, constant colour used")
        return LightDesc(path, "dome", L)
    if prim.IsA(UsdLux.DistantLight):
        angle = float(UsdLux.DistantLight(prim).GetAngleAttr().Get(tc))
        half = math.radians(angle) / 2
        solid = math.pi * math.sin(half) ** 2
        if norm and solid > 0:
            L = L / solid
        E = L * solid if solid > 0 else L  # angle 0: treat intensity as irradiance
        d = np.array([0.0, 0.0, -1.0]) @ A
        d /= np.linalg.norm(d)
        return LightDesc(path, "distant", L, direction=d, irradiance=E, extra={"angle_deg": angle})
    warnings.warn(f"{path}: light type {prim.GetTypeName()} not supported, ignored")
    return None


@dataclass
class SceneDesc:
    """Everything the Mitsuba scene is built from."""

    meshes: list
    lights: list
    meters_per_unit: float


def collect_scene(stage: Usd.Stage) -> SceneDesc:
    """Walk the stage (instance proxies included) and collect meshes and
    lights; skips LightVolumeAPI prims and invisible / proxy / guide prims."""
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    meshes, lights = [], []
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        if has_light_volume_api(prim):
            continue
        if prim.IsA(UsdGeom.Imageable) and not is_renderable(prim):
            continue
        if prim.IsA(UsdGeom.Mesh):
            m = mesh_desc(UsdGeom.Mesh(prim), world_matrix(xf, prim))
            if m is not None:
                meshes.append(m)
        elif (
            prim.HasAPI(UsdLux.LightAPI)
            or prim.IsA(UsdLux.BoundableLightBase)
            or prim.IsA(UsdLux.NonboundableLightBase)
        ):
            if prim.IsA(UsdGeom.Gprim):
                warnings.warn(f"{prim.GetPath()}: mesh lights not supported, ignored")
                continue
            lt = light_desc(prim, world_matrix(xf, prim))
            if lt is not None:
                lights.append(lt)
        elif prim.IsA(UsdGeom.Gprim):
            warnings.warn(f"{prim.GetPath()}: {prim.GetTypeName()} is not a Mesh, ignored")
    return SceneDesc(meshes, lights, float(UsdGeom.GetStageMetersPerUnit(stage)))


# ----------------------------------------------------------------------------
# Light-volume voxel centres
# ----------------------------------------------------------------------------


def volume_centres(stage: Usd.Stage, prim_path: str, voxels_per_meter: float | None = None):
    """World voxel centres of a light volume, flat order i + Rx*(j + Ry*k).

    Resolution per axis R = max(1, round(|row_a of the world 3x3| *
    metersPerUnit * voxelsPerMeter)), round half up; voxelsPerMeter is the
    prim's ``lightVolume:voxelsPerMeter`` (default 3) unless given.  If
    ``lightVolume:adaptiveResolution`` is authored false,
    ``lightVolume:resolution`` is used.  Returns (points (N,3), resolution (3,)
    int, world matrix 4x4 row-vector)."""
    prim = stage.GetPrimAtPath(prim_path)
    if not prim:
        raise ValueError(f"no prim at {prim_path}")
    M = world_matrix(UsdGeom.XformCache(Usd.TimeCode.Default()), prim)
    adaptive = prim.GetAttribute("lightVolume:adaptiveResolution")
    fixed = prim.GetAttribute("lightVolume:resolution")
    if adaptive and adaptive.HasAuthoredValue() and not adaptive.Get() and fixed and fixed.Get() is not None:
        R = np.array([max(1, int(x)) for x in fixed.Get()], dtype=np.int64)
    else:
        if voxels_per_meter is None:
            a = prim.GetAttribute("lightVolume:voxelsPerMeter")
            voxels_per_meter = float(a.Get()) if a and a.Get() is not None else 3.0
        mpu = UsdGeom.GetStageMetersPerUnit(stage)
        lengths = np.linalg.norm(M[:3, :3], axis=1) * mpu
        R = np.maximum(1, np.floor(lengths * voxels_per_meter + 0.5)).astype(np.int64)
    k, j, i = np.meshgrid(np.arange(R[2]), np.arange(R[1]), np.arange(R[0]), indexing="ij")
    local = (np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1) + 0.5) / R - 0.5
    return transform_points(M, local), R, M


# ----------------------------------------------------------------------------
# Mitsuba scene
# ----------------------------------------------------------------------------

_MI = None


def mitsuba(variant: str = "llvm_ad_rgb"):
    """Import mitsuba with ``variant`` set; points Dr.Jit at libLLVM 19 if
    DRJIT_LIBLLVM_PATH is unset (path recorded by setup_mitsuba.sh)."""
    global _MI
    if _MI is not None:
        return _MI
    if "DRJIT_LIBLLVM_PATH" not in os.environ:
        cands = [HERE / ".venv-mitsuba" / "llvm_path"]
        for c in cands:
            if c.exists() and Path(c.read_text().strip()).exists():
                os.environ["DRJIT_LIBLLVM_PATH"] = c.read_text().strip()
                break
        else:
            for p in (
                "/usr/lib/x86_64-linux-gnu/libLLVM-19.so",
                "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
                "/usr/lib/llvm-19/lib/libLLVM.so",
            ):
                if Path(p).exists():
                    os.environ["DRJIT_LIBLLVM_PATH"] = p
                    break
    import mitsuba as mi

    mi.set_variant(variant)
    _MI = mi
    return mi


def mi_rgb(c) -> dict:
    """Mitsuba RGB texture dict."""
    return {"type": "rgb", "value": [float(x) for x in c]}


def mi_bsdf(surface: Surface, double_sided: bool) -> dict:
    """Diffuse BSDF dict, wrapped in twosided for doubleSided meshes."""
    b = {"type": "diffuse", "reflectance": mi_rgb(surface.diffuse)}
    return {"type": "twosided", "bsdf": b} if double_sided else b


def mi_mesh(name: str, V: np.ndarray, F: np.ndarray, bsdf: dict, emitter: dict | None = None):
    """A Mitsuba Mesh object (flat face normals) from world-space arrays."""
    mi = mitsuba()
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    m = mi.Mesh(name, len(V), len(F), props=props, has_vertex_normals=False, has_vertex_texcoords=False)
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(np.ascontiguousarray(V, dtype=np.float32).ravel())
    p["faces"] = mi.UInt32(np.ascontiguousarray(F, dtype=np.uint32).ravel())
    p.update()
    return m


LIGHT_BSDFS = {
    "null": {"type": "null"},  # lights do not occlude (default, UsdLux semantic)
    "black": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},  # opaque
}


def mi_light(lt: LightDesc, light_bsdf: str = "null") -> dict | None:
    """Mitsuba dict for one light (area lights: shape + area emitter + the
    light BSDF); None for 'distant', handled separately."""
    mi = mitsuba()
    em = {"type": "area", "radiance": mi_rgb(lt.radiance)}
    bsdf = LIGHT_BSDFS[light_bsdf]
    if lt.kind in ("rect", "disk"):
        return {
            "type": "rectangle" if lt.kind == "rect" else "disk",
            "to_world": mi.ScalarTransform4f(lt.to_world),
            "bsdf": bsdf,
            "emitter": em,
        }
    if lt.kind == "sphere":
        return {
            "type": "sphere",
            "center": [float(x) for x in lt.centre],
            "radius": float(lt.radius),
            "bsdf": bsdf,
            "emitter": em,
        }
    if lt.kind == "cylinder":
        return {
            "type": "cylinder",
            "p0": [float(x) for x in lt.extra["p0"]],
            "p1": [float(x) for x in lt.extra["p1"]],
            "radius": float(lt.radius),
            "bsdf": bsdf,
            "emitter": em,
        }
    if lt.kind == "dome":
        return {"type": "constant", "radiance": mi_rgb(lt.radiance)}
    if lt.kind == "distant":
        return {
            "type": "directional",
            "direction": [float(x) for x in lt.direction],
            "irradiance": mi_rgb(lt.irradiance),
        }
    raise ValueError(lt.kind)


def build_scenes(desc: SceneDesc, light_bsdf: str = "null"):
    """(full Mitsuba scene, geometry-only scene for visibility)."""
    mi = mitsuba()
    geo = {"type": "scene"}
    for n, m in enumerate(desc.meshes):
        em = {"type": "area", "radiance": mi_rgb(m.surface.emissive)} if m.surface.emissive else None
        if em is not None and m.double_sided:
            warnings.warn(f"{m.path}: doubleSided emissive mesh emits from its front side only")
        geo[f"mesh{n}"] = mi_mesh(f"mesh{n}", m.V, m.F, mi_bsdf(m.surface, m.double_sided), em)
    full = dict(geo)
    domes = [lt for lt in desc.lights if lt.kind == "dome"]
    if len(domes) > 1:  # Mitsuba takes one environment: sum the constants
        warnings.warn("several DomeLights: radiances summed into one constant emitter")
        domes[0] = LightDesc(domes[0].path, "dome", sum(d.radiance for d in domes))
    for n, lt in enumerate([lt for lt in desc.lights if lt.kind != "dome"] + domes[:1]):
        full[f"light{n}"] = mi_light(lt, light_bsdf)
    if not domes:
        # Mitsuba's path integrator zeroes the result of a ray that meets only
        # null-BSDF surfaces (lights) and then escapes, unless the scene has an
        # environment emitter ('valid_ray').  A black, never-sampled constant
        # environment keeps such rays (e.g. a point seeing a light against the
        # void) without changing any estimate.
        full["void"] = {"type": "constant", "radiance": mi_rgb((0.0, 0.0, 0.0)), "sampling_weight": 0.0}
    return mi.load_dict(full), mi.load_dict(geo)


# ----------------------------------------------------------------------------
# Estimation
# ----------------------------------------------------------------------------


class RefSH(NamedTuple):
    """Result of :func:`reference_sh` (indexable: [0] = L0, [1] = L1)."""

    L0: np.ndarray  # (N, 3) float64 mean radiance
    L1: np.ndarray  # (N, 3, 3) float64, L1[i, c] = vector of channel c
    L0_stderr: np.ndarray  # (N, 3) standard error of L0
    L1_stderr: np.ndarray  # (N, 3, 3) standard error of each L1 component
    seconds: float  # wall time of the whole call
    trace_seconds: float  # of which tracing + accumulation
    spp: int
    method: str


class Accum:
    """Per-point float64 sums of an estimator X with L0 = E[X], L1 = 2 E[X w].

    For directions w with solid-angle pdf p and radiance L, X = L / (4 pi p)
    (X = L for uniform sphere directions)."""

    def __init__(self, n_points: int):
        self.n = n_points
        self.s0 = np.zeros((n_points, 3))
        self.s1 = np.zeros((n_points, 3, 3))
        self.s2 = np.zeros((n_points, 3))
        self.s3 = np.zeros((n_points, 3, 3))

    def add(self, pid: np.ndarray, X: np.ndarray, w: np.ndarray) -> None:
        """Add samples: point ids (n,), X (n,3), unit directions w (n,3)."""
        starts = np.flatnonzero(np.r_[True, pid[1:] != pid[:-1]])
        seg = len(pid) // len(starts)
        if (
            seg * len(starts) == len(pid)
            and np.all(np.diff(starts) == seg)
            and len(np.unique(pid[starts])) == len(starts)
        ):
            # equal contiguous segments (the usual case): batched reductions
            Xr, wr = X.reshape(-1, seg, 3), w.reshape(-1, seg, 3)
            ids = pid[starts]
            self.s0[ids] += Xr.sum(axis=1)
            self.s1[ids] += np.matmul(Xr.transpose(0, 2, 1), wr)
            self.s2[ids] += np.einsum("psc,psc->pc", Xr, Xr)
            self.s3[ids] += np.matmul((Xr * Xr).transpose(0, 2, 1), wr * wr)
            return
        Xw = (X[:, :, None] * w[:, None, :]).reshape(-1, 9)
        cols = np.concatenate([X, Xw, X * X, Xw * Xw], axis=1)
        if len(pid) > 1 and np.any(pid[1:] < pid[:-1]):
            sums = np.stack([np.bincount(pid, weights=cols[:, j], minlength=self.n) for j in range(24)], axis=1)
            ids = np.arange(self.n)
        else:  # point-major order: one segmented reduction
            sums = np.add.reduceat(cols, starts, axis=0)
            ids = pid[starts]
        self.s0[ids] += sums[:, 0:3]
        self.s1[ids] += sums[:, 3:12].reshape(-1, 3, 3)
        self.s2[ids] += sums[:, 12:15]
        self.s3[ids] += sums[:, 15:24].reshape(-1, 3, 3)

    def result(self, count: int):
        """(L0, L1, variance of L0, variance of L1) for ``count`` samples per
        point."""
        L0 = self.s0 / count
        m1 = self.s1 / count
        k = count / max(count - 1, 1)
        var0 = np.maximum(0.0, self.s2 / count - L0 * L0) * k
        var1 = 4.0 * np.maximum(0.0, self.s3 / count - m1 * m1) * k
        return L0, 2.0 * m1, var0 / count, var1 / count


def uniform_sphere(rng: np.random.Generator, n: int) -> np.ndarray:
    """n iid uniform directions on the unit sphere (float64)."""
    z = rng.uniform(-1.0, 1.0, n)
    phi = rng.uniform(0.0, 2 * math.pi, n)
    s = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def _basis(a: np.ndarray):
    """Two unit vectors completing the unit vectors a (n,3) to orthonormal
    frames."""
    sign = np.where(a[:, 2] >= 0, 1.0, -1.0)
    k = -1.0 / (sign + a[:, 2])
    b = a[:, 0] * a[:, 1] * k
    t = np.stack([1.0 + sign * a[:, 0] ** 2 * k, sign * b, -sign * a[:, 0]], axis=1)
    u = np.stack([b, sign + a[:, 1] ** 2 * k, -a[:, 1]], axis=1)
    return t, u


def _ray(mi, o: np.ndarray, d: np.ndarray, maxt: np.ndarray | None = None, diff: bool = True):
    """Batch ray from (n,3) numpy origins and directions (float32)."""
    o = np.ascontiguousarray(o, dtype=np.float32)
    d = np.ascontiguousarray(d, dtype=np.float32)
    cls = mi.RayDifferential3f if diff else mi.Ray3f
    r = cls(mi.Point3f(o[:, 0], o[:, 1], o[:, 2]), mi.Vector3f(d[:, 0], d[:, 1], d[:, 2]))
    if maxt is not None:
        r.maxt = mi.Float(np.ascontiguousarray(maxt, dtype=np.float32))
    return r


def spherical_rect_setup(o: np.ndarray, corner: np.ndarray, ex: np.ndarray, ey: np.ndarray) -> dict:
    """Per-point constants for uniform solid-angle sampling of a rectangle
    (orthogonal edges ex, ey from ``corner``) seen from points o (n,3), after
    Urena, Fajardo and King, "An area-preserving parametrization for
    spherical rectangles" (EGSR 2013).  Key ``S`` is the solid angle."""
    exl, eyl = float(np.linalg.norm(ex)), float(np.linalg.norm(ey))
    x, y = ex / exl, ey / eyl
    z = np.cross(x, y)
    dv = corner[None, :] - o
    x0, y0, z0 = dv @ x, dv @ y, dv @ z
    flip = z0 > 0  # work with the rectangle on the -z side of the local frame
    z0 = np.minimum(np.where(flip, -z0, z0), -1e-12 * (exl + eyl))
    x1, y1 = x0 + exl, y0 + eyl

    def unit(a):
        return a / np.linalg.norm(a, axis=1, keepdims=True)

    def vec(a, b):
        return np.stack([a, b, z0], axis=1)

    v00, v01, v10, v11 = vec(x0, y0), vec(x0, y1), vec(x1, y0), vec(x1, y1)
    n0 = unit(np.cross(v00, v10))
    n1 = unit(np.cross(v10, v11))
    n2 = unit(np.cross(v11, v01))
    n3 = unit(np.cross(v01, v00))

    def ang(a, b):
        return np.arccos(np.clip(-np.einsum("ij,ij->i", a, b), -1.0, 1.0))

    g0, g1, g2, g3 = ang(n0, n1), ang(n1, n2), ang(n2, n3), ang(n3, n0)
    k = 2 * math.pi - g2 - g3
    S = np.maximum(g0 + g1 - k, 0.0)
    # sampled point = o + xu*x + yv*y + z0*zs
    zs = np.where(flip[:, None], -z[None, :], z[None, :])
    return dict(
        x=x, y=y, zs=zs, x0=x0, y0=y0, z0=z0, x1=x1, y1=y1, b0=n0[:, 2], b1=n2[:, 2], k=k, S=S, exl=exl, eyl=eyl
    )


def spherical_rect_sample(pre: dict, o: np.ndarray, pid: np.ndarray, u1: np.ndarray, u2: np.ndarray):
    """Sample the rectangle of :func:`spherical_rect_setup` uniformly in solid
    angle from points o (n,3) whose setup rows are ``pid``.

    Returns (q (n,3) sampled points, S (n,) solid angle, st (n,2) position in
    [0,1]^2 along ex, ey)."""
    x0, y0, z0, x1, y1 = (pre[k][pid] for k in ("x0", "y0", "z0", "x1", "y1"))
    b0, b1, k, S = pre["b0"][pid], pre["b1"][pid], pre["k"][pid], pre["S"][pid]
    au = u1 * S + k
    sin_au = np.sin(au)
    sin_au = np.where(np.abs(sin_au) < 1e-300, 1e-300, sin_au)
    fu = (np.cos(au) * b0 - b1) / sin_au
    cu = np.clip(np.sign(fu) / np.sqrt(fu * fu + b0 * b0), -1.0, 1.0)
    xu = np.clip(-(cu * z0) / np.sqrt(np.maximum(1.0 - cu * cu, 1e-300)), x0, x1)
    dd2 = xu * xu + z0 * z0
    h0 = y0 / np.sqrt(dd2 + y0 * y0)
    h1 = y1 / np.sqrt(dd2 + y1 * y1)
    hv = h0 + u2 * (h1 - h0)
    hv2 = hv * hv
    yv = np.where(hv2 < 1 - 1e-12, hv * np.sqrt(dd2 / np.maximum(1.0 - hv2, 1e-300)), y1)
    yv = np.clip(yv, y0, y1)
    q = o + xu[:, None] * pre["x"][None, :] + yv[:, None] * pre["y"][None, :] + z0[:, None] * pre["zs"][pid]
    st = np.stack([(xu - x0) / pre["exl"], (yv - y0) / pre["eyl"]], axis=1)
    return q, S, st


def light_setup(lt: LightDesc, points: np.ndarray) -> dict | None:
    """Per-point constants for :func:`light_sample` (solid-angle sampling of
    unsheared rect/disk lights), else None."""
    if lt.kind not in ("rect", "disk"):
        return None
    T = lt.to_world
    a, b = T[:3, 0], T[:3, 1]
    if abs(a @ b) > 1e-9 * np.linalg.norm(a) * np.linalg.norm(b):
        return None
    pre = spherical_rect_setup(points, T[:3, 3] - a - b, 2 * a, 2 * b)
    pre["front"] = (points - T[:3, 3]) @ lt.extra["normal"] > 0
    return pre


def light_sample(lt: LightDesc, points: np.ndarray, pid: np.ndarray, rng: np.random.Generator, pre: dict | None = None):
    """Sample a direction from each points[pid] towards an area light.

    rect: uniform in solid angle (spherical rectangle); disk: the same on its
    bounding square with rejection (both need ``pre`` from
    :func:`light_setup`); sheared rect/disk and cylinder: uniform by area;
    sphere: uniform in the subtended cone.  Returns (w (n,3) unit, dist (n,)
    to the sampled light point, X (n,3) = L_e / (4 pi pdf_solid_angle), 0
    where the emitting side is not facing the point)."""
    P = points[pid]
    n = len(P)
    u1, u2 = rng.random(n), rng.random(n)
    if lt.kind == "sphere":
        v = lt.centre[None, :] - P
        d = np.linalg.norm(v, axis=1)
        inside = d <= lt.radius
        d = np.where(inside, 2 * lt.radius + 1.0, d)
        a = v / d[:, None]
        s2max = (lt.radius / d) ** 2
        one_minus_cmax = s2max / (1.0 + np.sqrt(1.0 - s2max))
        cos_t = 1.0 - u1 * one_minus_cmax
        sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t * cos_t))
        phi = 2 * math.pi * u2
        t, b = _basis(a)
        w = a * cos_t[:, None] + (t * np.cos(phi)[:, None] + b * np.sin(phi)[:, None]) * sin_t[:, None]
        dist = d * cos_t - np.sqrt(np.maximum(0.0, lt.radius**2 - (d * sin_t) ** 2))
        X = np.where(inside[:, None], 0.0, lt.radiance[None, :] * (one_minus_cmax / 2.0)[:, None])
        return w, dist, X
    if lt.kind in ("rect", "disk"):
        T = lt.to_world
        if pre is not None:
            # Solid-angle sampling of the rectangle (the disk's bounding square,
            # disk points kept by rejection): no variance from 1/d^2 or cosines.
            q, S, st = spherical_rect_sample(pre, P, pid, u1, u2)
            inside = np.ones(n, dtype=bool) if lt.kind == "rect" else ((2 * st - 1) ** 2).sum(axis=1) <= 1.0
            v = q - P
            dist = np.linalg.norm(v, axis=1)
            w = v / np.maximum(dist, 1e-30)[:, None]
            g = np.where(pre["front"][pid] & inside, S / (4 * math.pi), 0.0)
            return w, dist, lt.radiance[None, :] * g[:, None]
        if lt.kind == "rect":
            loc = np.stack([2 * u1 - 1, 2 * u2 - 1], axis=1)
        else:
            r = np.sqrt(u1)
            loc = np.stack([r * np.cos(2 * math.pi * u2), r * np.sin(2 * math.pi * u2)], axis=1)
        q = loc @ T[:3, :2].T + T[:3, 3]
        nrm = np.broadcast_to(lt.extra["normal"], q.shape)
    elif lt.kind == "cylinder":
        p0, p1 = lt.extra["p0"], lt.extra["p1"]
        ax = (p1 - p0) / np.linalg.norm(p1 - p0)
        e1, e2 = _basis(ax[None, :])
        phi = 2 * math.pi * u2
        nrm = e1 * np.cos(phi)[:, None] + e2 * np.sin(phi)[:, None]
        q = p0[None, :] + u1[:, None] * (p1 - p0)[None, :] + lt.radius * nrm
    else:
        raise ValueError(lt.kind)
    v = q - P
    dist = np.linalg.norm(v, axis=1)
    w = v / np.maximum(dist, 1e-30)[:, None]
    cos_l = -np.einsum("ij,ij->i", w, nrm)
    g = np.where(cos_l > 0, lt.area * cos_l / np.maximum(dist * dist, 1e-30), 0.0) / (4 * math.pi)
    return w, dist, lt.radiance[None, :] * g[:, None]


def _visible(mi, geo_scene, P: np.ndarray, w: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Unoccluded (by geometry only) segments P -> P + w*dist, ended 1e-4 short."""
    ray = _ray(mi, P, w, maxt=dist * (1.0 - 1e-4), diff=False)
    return ~np.array(geo_scene.ray_test(ray), dtype=bool)


def distant_direct(geo_scene, lights: list, points: np.ndarray):
    """Analytic direct term of delta DistantLights at the points, visibility
    by Mitsuba ray_test in the geometry-only scene: (dL0 (N,3), dL1 (N,3,3))."""
    mi = mitsuba()
    N = len(points)
    dL0 = np.zeros((N, 3))
    dL1 = np.zeros((N, 3, 3))
    for lt in lights:
        if lt.kind != "distant":
            continue
        w = np.broadcast_to(-lt.direction, points.shape)  # towards the sun
        vis = _visible(mi, geo_scene, points, w, np.full(N, np.inf))
        dL0 += vis[:, None] * lt.irradiance[None, :] / (4 * math.pi)
        dL1 += vis[:, None, None] * lt.irradiance[None, :, None] * w[:, None, :] / (2 * math.pi)
    return dL0, dL1


def _chunks(total: int, chunk: int, spp: int):
    """(chunk index, point id per lane (chunk,), live lanes n) over
    point-major sample order; the last chunk is padded with point 0."""
    for c in range((total + chunk - 1) // chunk):
        r0 = c * chunk
        n = min(chunk, total - r0)
        pid = (r0 + np.arange(chunk)) // spp
        pid[n:] = 0
        yield c, pid, n


def reference_sh(
    stage_path: str,
    points: np.ndarray,
    spp: int,
    seed: int = 0,
    *,
    method: str = "split",
    light_spp: int | None = None,
    chunk: int = 1 << 20,
    light_bsdf: str = "null",
    rr_depth: int | None = None,
    include_distant_direct: bool = True,
    progress: bool = False,
) -> RefSH:
    """Mitsuba reference L0/L1 at world ``points`` (N,3).

    method='brute': ``spp`` uniform sphere directions per point, radiance of
    each by ``path.sample`` in the full scene (lights crossed by the ray are
    seen through their null BSDF).
    method='split' (default, same expectation, far less noise): incident
    radiance = direct emission of the (non-occluding) lights + radiance from
    the first geometry hit.  The first is integrated by light sampling
    (``light_spp`` samples per point and area light, default spp/4, Mitsuba shadow rays
    against geometry only); the second with ``spp`` uniform directions: Mitsuba
    finds the first geometry hit, and ``path.sample`` is started just short of
    it (so lights along the primary segment are not counted twice); a miss
    sees the DomeLight constant.
    Both: delta DistantLights' direct term is added analytically (see
    :func:`distant_direct`).  Batches of ``chunk`` rays, float64 sums.
    Returns :class:`RefSH`; L0_stderr / L1_stderr = sqrt(sum of the
    estimators' variances) (the analytic distant-light term has none)."""
    t0 = time.perf_counter()
    mi = mitsuba()
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    N = len(points)
    spp = int(spp)
    light_spp = max(1, spp // 4) if light_spp is None else int(light_spp)
    desc = collect_scene(Usd.Stage.Open(str(stage_path)))
    scene, geo = build_scenes(desc, light_bsdf)
    integ = {"type": "path", "max_depth": -1, "hide_emitters": False}
    if rr_depth is not None:
        integ["rr_depth"] = int(rr_depth)
    integrator = mi.load_dict(integ)
    sampler = mi.load_dict({"type": "independent"})
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))
    dome = sum((lt.radiance for lt in desc.lights if lt.kind == "dome"), np.zeros(3))
    area_lights = [lt for lt in desc.lights if lt.kind in ("rect", "disk", "sphere", "cylinder")]

    t1 = time.perf_counter()
    total = N * spp
    ck = int(min(chunk, max(total, 1)))
    acc = Accum(N)
    n_chunks = (total + ck - 1) // ck
    for c, pid, n in _chunks(total, ck, spp):
        d = uniform_sphere(rng, ck)
        P = points[pid]
        sampler.seed((int(seed) * 1000003 + c) & 0x7FFFFFFF, ck)
        if method == "brute":
            spec, _, _ = integrator.sample(scene, sampler, _ray(mi, P, d))
            X = np.array(spec, dtype=np.float64).reshape(3, ck).T
        elif method == "split":
            pi = geo.ray_intersect_preliminary(_ray(mi, P, d, diff=False))
            t = np.array(pi.t, dtype=np.float64)
            hit = np.array(pi.is_valid(), dtype=bool) & np.isfinite(t)
            t = np.where(hit, t, 0.0)
            hp = P + d * t[:, None]
            eps = np.minimum(t, np.maximum(1e-4 * t, 1e-5 * (1.0 + np.abs(hp).max(axis=1))))
            spec, _, _ = integrator.sample(scene, sampler, _ray(mi, P + d * (t - eps)[:, None], d))
            X = np.array(spec, dtype=np.float64).reshape(3, ck).T
            X[~hit] = dome
        else:
            raise ValueError(method)
        X, P, d, pid = X[:n], P[:n], d[:n], pid[:n]
        bad = ~np.isfinite(X)
        if bad.any():
            warnings.warn(f"{bad.sum()} non-finite radiance values set to 0")
            X[bad] = 0.0
        acc.add(pid, X, d)
        if progress and (c % max(1, n_chunks // 20) == 0 or c == n_chunks - 1):
            el = time.perf_counter() - t1
            print(
                f"  paths: chunk {c + 1}/{n_chunks}  {el:.1f}s  eta {el / (c + 1) * (n_chunks - c - 1):.0f}s",
                file=sys.stderr,
                flush=True,
            )
    L0, L1, var, var1 = acc.result(spp)

    if method == "split" and area_lights:
        total_l = N * light_spp
        ckl = int(min(chunk, max(total_l, 1)))
        for lt in area_lights:
            lacc = Accum(N)
            pre = light_setup(lt, points)
            for _c, pid, n in _chunks(total_l, ckl, light_spp):
                pid = pid[:n]
                w, dist, X = light_sample(lt, points, pid, rng, pre)
                live = X.max(axis=1) > 0
                if live.any():
                    vis = np.zeros(n, dtype=bool)
                    vis[live] = _visible(mi, geo, points[pid[live]], w[live], dist[live])
                    X = X * vis[:, None]
                lacc.add(pid, X, w)
            l0, l1, v, v1 = lacc.result(light_spp)
            L0, L1, var, var1 = L0 + l0, L1 + l1, var + v, var1 + v1
            if progress:
                print(f"  light {lt.path}: {time.perf_counter() - t1:.1f}s", file=sys.stderr, flush=True)
    t2 = time.perf_counter()
    if include_distant_direct:
        dL0, dL1 = distant_direct(geo, desc.lights, points)
        L0, L1 = L0 + dL0, L1 + dL1
    return RefSH(L0, L1, np.sqrt(var), np.sqrt(var1), time.perf_counter() - t0, t2 - t1, spp, method)


# ----------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--points", help=".npy (N,3) world points")
    src.add_argument("--volume-centres", metavar="PRIM_PATH", help="use a light volume's voxel centres")
    ap.add_argument("--spp", type=int, default=65536)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--light-spp", type=int, default=None, help="light samples per point and light (split; default spp/4)"
    )
    ap.add_argument("--method", choices=["split", "brute"], default="split")
    ap.add_argument("--chunk", type=int, default=1 << 20, help="rays per Mitsuba batch")
    ap.add_argument(
        "--light-bsdf",
        choices=sorted(LIGHT_BSDFS),
        default="null",
        help="null: lights do not occlude (UsdLux); black: opaque light shapes",
    )
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    extra = {}
    if args.points:
        points = np.load(args.points).astype(np.float64).reshape(-1, 3)
    else:
        stage = Usd.Stage.Open(args.stage)
        points, R, M = volume_centres(stage, args.volume_centres)
        extra = {"resolution": R, "world_matrix": M, "prim_path": args.volume_centres}
        print(f"{args.volume_centres}: resolution {tuple(int(x) for x in R)} = {len(points)} voxels", file=sys.stderr)
    res = reference_sh(
        args.stage,
        points,
        args.spp,
        args.seed,
        chunk=args.chunk,
        method=args.method,
        light_spp=args.light_spp,
        light_bsdf=args.light_bsdf,
        progress=True,
    )
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        args.out,
        L0=res.L0,
        L1=res.L1,
        L0_stderr=res.L0_stderr,
        L1_stderr=res.L1_stderr,
        spp=res.spp,
        seconds=res.seconds,
        trace_seconds=res.trace_seconds,
        points=points,
        seed=args.seed,
        light_bsdf=args.light_bsdf,
        method=res.method,
        light_spp=args.light_spp if args.light_spp is not None else max(1, res.spp // 4),
        stage=str(args.stage),
        mitsuba_version=mitsuba().__version__,
        **extra,
    )
    m = res.L0.mean(axis=0)
    rms = np.sqrt((res.L0_stderr**2).mean(axis=0))
    print(
        f"wrote {args.out}: {len(points)} points x {res.spp} spp in {res.seconds:.1f}s "
        f"({len(points) * res.spp / res.trace_seconds / 1e6:.2f} M rays/s); mean L0 {m}; "
        f"RMS stderr / mean L0 {rms / np.where(m > 0, m, 1)}",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
