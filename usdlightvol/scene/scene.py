"""The bake's view of a stage: triangles with albedo and emission, UsdLux lights and volumes.

Per triangle the Scene keeps its material's albedo and emission with textures at their image
means (`albedo`, `emission`: the constant fast path and the emitters' pick weights); where a
material has textures or opacity, `surface` (surface.SurfaceSet) holds its per-hit inputs and
the triangle's per-corner texture coordinates, and `albedo_at` / `emission_at` answer at hits.

Only what the volumes need is kept: visible geometry of purpose default or render (meshes,
subdivision surfaces refined towards their limit by subdiv.py, implicit shapes tessellated by
shapes.py; instance proxies and PointInstancer instances expanded, each prototype triangulated
once), lights with non-zero emission that link to something, and LightVolumeAPI prims (never
geometry themselves).  Composition errors a bake survives and layers with other units are
warnings (composition.py); what was approximated or ignored is counted in
`Scene.approximations`.  Positions are float64 in
stage units, shifted by `origin` (the centre of the geometry's bounds; of the volumes' when
there is no geometry) so that Embree's float32 keeps its precision far from the world origin.
Neither the origin nor `extent` depends on the volumes when there is geometry: a volume's
numbers then do not change when another volume is added (pipeline/caches.py).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom, UsdLux, UsdShade

from usdlightvol.errors import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.lights.dome import DomeLight
from usdlightvol.lights.light import Light
from usdlightvol.lights.point import PointLight
from usdlightvol.lights.usdlux import read_light
from usdlightvol.scene import shapes, subdiv
from usdlightvol.scene.materials import DEFAULT_ALBEDO, MaterialReader, Response
from usdlightvol.scene.surface import Const, Material, SurfaceSet
from usdlightvol.scene.tally import Tally
from usdlightvol.scene.textures import load_asset
from usdlightvol.usd import composition, schema
from usdlightvol.usd.volumes import LightVolume, gf_to_numpy, read_volume

log = logging.getLogger("usdlightvol")

CHORD_FRACTION = 0.05  # curved surfaces: chord error at most this fraction of the smallest voxel
MAX_SUBDIV_FACES = 2_000_000  # automatic subdivision levels stay under this many faces per mesh
PLACE_CHUNK = 500_000  # instance triangles transformed per numpy batch


@dataclass
class Scene:
    origin: np.ndarray  # (3,) world position of the bake frame's origin
    vertices: np.ndarray  # (V, 3) float64, world - origin
    triangles: np.ndarray  # (T, 3) int32, counter-clockwise seen from the front
    albedo: np.ndarray  # (T, 3)
    emission: np.ndarray  # (T, 3) emitted radiance (nits)
    double_sided: np.ndarray  # (T,) bool
    prim_of: np.ndarray  # (T,) index into prim_paths
    prim_paths: list[str]
    lights: list[Light]
    volumes: list[LightVolume]
    meters_per_unit: float
    up_axis: str
    warnings: list[str] = field(default_factory=list)
    link_paths: list[str] = field(default_factory=list)  # per prim_paths entry: path for light linking
    approximations: list[str] = field(default_factory=list)  # what the read approximated or ignored, with counts
    surface: SurfaceSet | None = None  # per-hit textures and opacity (None: every material constant and opaque)

    def albedo_at(self, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """(N, 3) albedo at hits on triangles tri with barycentrics (b1, b2) (Hits.u, Hits.v):
        texture lookups where the material has textures, else the per-triangle albedo."""
        if self.surface is None or not self.surface.any_textured:
            return self.albedo[tri]
        return self.surface.albedo(self.albedo, tri, b1, b2)

    def emission_at(self, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
        """(N, 3) emitted radiance (nits) at hits, as albedo_at."""
        if self.surface is None or not self.surface.any_textured:
            return self.emission[tri]
        return self.surface.emission(self.emission, tri, b1, b2)

    def barycentrics(self, tri: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b1, b2) of points p (N, 3, bake frame) projected onto triangles tri."""
        v = self.vertices[self.triangles[tri]]
        e1, e2, w = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], p - v[:, 0]
        d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
        w1, w2 = (w * e1).sum(1), (w * e2).sum(1)
        det = d11 * d22 - d12 * d12
        with np.errstate(divide="ignore", invalid="ignore"):
            b1 = np.nan_to_num((d22 * w1 - d12 * w2) / det)
            b2 = np.nan_to_num((d11 * w2 - d12 * w1) / det)
        return b1, b2

    @property
    def dome(self) -> list[DomeLight]:
        return [light for light in self.lights if isinstance(light, DomeLight)]

    @property
    def sampled_lights(self) -> list[Light]:
        return [light for light in self.lights if not isinstance(light, DomeLight)]

    def normals(self) -> np.ndarray:
        """(T, 3) unit geometric normals of the front faces."""
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def extent(self) -> float:
        """A length scale of the scene (stage units): the diagonal of the geometry's bounds, or of
        the volumes' where there is no geometry (so that no volume changes it for another)."""
        pts = [self.vertices] if len(self.vertices) else []
        for vol in self.volumes if not pts else ():
            c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
            pts.append(c @ vol.world[:3, :3] + vol.world[3, :3] - self.origin)
        allp = np.concatenate(pts) if pts else np.zeros((1, 3))
        return max(float(np.linalg.norm(allp.max(0) - allp.min(0))), 1e-6)


def _warn(scene_warnings: list[str], msg: str) -> None:
    scene_warnings.append(msg)
    log.warning(msg)


def _warn_negative_sizes(prim: Usd.Prim, time: Usd.TimeCode, warnings: list[str]) -> None:
    """A warning for each negative light size (read_light uses its magnitude)."""
    for name in ("inputs:radius", "inputs:width", "inputs:height", "inputs:length"):
        attr = prim.GetAttribute(name)
        value = attr.Get(time) if attr and attr.HasAuthoredValue() else None
        if isinstance(value, (int, float)) and value < 0:
            _warn(warnings, f"{prim.GetPath()}: {name} is negative ({value:.6g}); its magnitude {-value:.6g} is used")


def _light_texture(attr: Usd.Attribute, owner: str, warnings: list[str]) -> np.ndarray:
    """A light's texture (the DomeLight's inputs:texture:file) with every texel that is not a
    finite radiance >= 0 read as black, and a warning naming the file and how many there were."""
    image = load_asset(attr, owner)
    finite = np.isfinite(image)
    bad_value = (~finite).any(axis=-1)
    negative = (finite & (image < 0)).any(axis=-1)
    if bad_value.any() or negative.any():
        counts = [
            f"{int(n)} {what}" for n, what in ((bad_value.sum(), "NaN or Inf"), (negative.sum(), "negative")) if n
        ]
        black = "every texel: the light is black" if (bad_value | negative).all() else "read as black"
        _warn(
            warnings,
            f"{owner}: {attr.Get().path}: {' and '.join(counts)} texel(s) of {bad_value.size} are not a radiance "
            f"(>= 0, finite); {black}",
        )
        image = np.where(finite & (image >= 0), image, image.dtype.type(0))
    return image


def _triangulate(counts: np.ndarray, holes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation: (T, 3) positions into faceVertexIndices, and (T,) face index."""
    counts = counts.astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    keep = counts >= 3
    if len(holes):
        keep[holes[(holes >= 0) & (holes < len(counts))]] = False
    faces = np.nonzero(keep)[0]
    ntri = counts[faces] - 2
    face_of = np.repeat(faces, ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)  # 0..n-3 within face
    s = starts[face_of]
    return np.stack([s, s + k + 1, s + k + 2], axis=1), face_of


@dataclass
class _Local:
    """One gprim's triangles in its own space, read and triangulated once (shared by instances)."""

    points: np.ndarray  # (V, 3) local positions
    tri: np.ndarray  # (T, 3) vertex indices, front counter-clockwise
    albedo: np.ndarray  # (T, 3)
    emission: np.ndarray  # (T, 3)
    double: bool
    material: np.ndarray  # (T,) index into the collector's materials (-1: constant)
    st: np.ndarray  # (T, 3, 2) per-corner texture coordinates (0 without textures)


class _MeshCollector:
    """Triangles of meshes, implicit shapes and subdivision surfaces.  `tol` is the chord error
    allowed in world units (CHORD_FRACTION of the smallest voxel); geometry shared by instances
    (instance proxies of one prototype, PointInstancer prototypes) is read once per key."""

    def __init__(
        self,
        stage: Usd.Stage,
        time,
        warnings: list[str],
        tol: float = 0.0,
        strict: bool = False,
        subdiv_level: int | None = None,
        mtlx_arcs=(),
        tally: Tally | None = None,
    ):
        self.time = time
        self.tally = tally or Tally()
        self.materials = MaterialReader(time, warnings, strict, list(mtlx_arcs), self.tally)
        self.warnings = warnings
        self.tol = tol
        self.subdiv_level = subdiv_level
        self.parts: list[tuple] = []
        self.prim_paths: list[str] = []
        self.link_paths: list[str] = []
        self._locals: dict[str, _Local | None] = {}
        self.surfaces: list[Material] = []  # materials with per-hit inputs
        # id(material) -> its index in surfaces; ("mean", i) -> surfaces[i] at its textures' means
        self._surface_ids: dict[int | tuple[str, int], int] = {}

    def add(self, gprim, world: np.ndarray, label: str, link_path: str | None = None, key: str | None = None) -> None:
        """Triangles of one gprim under `world`; label names it in messages, link_path (default
        label) is the prim path that light-link collections are asked about; key (e.g. the
        prototype prim's path) shares the local triangulation between instances."""
        self.add_instances(gprim, world[None], [label], [link_path or label], key)

    def add_instances(
        self, gprim, worlds: np.ndarray, labels: list[str], link_paths: list[str], key: str | None = None
    ) -> None:
        """Triangles of one gprim under each of worlds (K, 4, 4), triangulated once."""
        prim = gprim.GetPrim()
        scale = float(np.max(np.linalg.norm(worlds[:, :3, :3], axis=2))) if len(worlds) else 1.0
        k = key or str(prim.GetPath())
        if k not in self._locals:
            self._locals[k] = self._local(prim, labels[0], self.tol / max(scale, 1e-30))
        loc = self._locals[k]
        if loc is None:
            return
        step = max(1, PLACE_CHUNK // max(len(loc.tri), 1))
        for k0 in range(0, len(worlds), step):
            self._place(loc, worlds[k0 : k0 + step], labels[k0 : k0 + step], link_paths[k0 : k0 + step])

    def _place(self, loc: _Local, worlds: np.ndarray, labels: list[str], links: list[str]) -> None:
        """Transform a local triangulation by each of worlds (K, 4, 4) at once; drop triangles
        with non-finite points or degenerate after the transform (each instance its own prim id)."""
        K, P, T = len(worlds), len(loc.points), len(loc.tri)
        wp = np.einsum("pj,kji->kpi", loc.points, worlds[:, :3, :3]) + worlds[:, None, 3, :3]
        mirrored = np.linalg.det(worlds[:, :3, :3]) < 0  # mirrored: keep the visual front
        tri = np.where(mirrored[:, None, None], loc.tri[None][:, :, [0, 2, 1]], loc.tri[None])
        bad = ~np.all(np.isfinite(wp), axis=2)  # (K, P)
        ok = ~np.take_along_axis(bad, tri.reshape(K, -1), axis=1).reshape(K, T, 3).any(axis=2)
        for k in np.nonzero(bad.any(axis=1))[0]:
            _warn(
                self.warnings,
                f"{labels[k]}: {int(bad[k].sum())} NaN or infinite points; "
                f"{int((~ok[k]).sum())} triangles using them skipped",
            )
        wp = np.where(bad[..., None], 0.0, wp)
        v = wp[np.arange(K)[:, None, None], tri]  # (K, T, 3, 3)
        e1, e2 = v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0]
        area2 = np.linalg.norm(np.cross(e1, e2), axis=2)
        edge2 = np.maximum((e1 * e1).sum(axis=2), (e2 * e2).sum(axis=2))
        ok &= area2 > 1e-12 * edge2  # degenerate relative to its own size, anywhere
        keep = np.nonzero(ok.any(axis=1))[0]
        if len(keep) == 0:
            return
        pid0 = len(self.prim_paths)
        self.prim_paths.extend(labels[k] for k in keep)
        self.link_paths.extend(links[k] for k in keep)
        okk = ok[keep]
        tri_all = (tri[keep] + (np.arange(len(keep)) * P)[:, None, None])[okk]
        pid = np.broadcast_to((pid0 + np.arange(len(keep)))[:, None], okk.shape)[okk]
        st = np.where(mirrored[keep][:, None, None, None], loc.st[None][:, :, [0, 2, 1]], loc.st[None])
        self.parts.append(
            (
                wp[keep].reshape(-1, 3),
                tri_all,
                np.broadcast_to(loc.albedo, okk.shape + (3,))[okk],
                np.broadcast_to(loc.emission, okk.shape + (3,))[okk],
                np.full(len(tri_all), loc.double),
                pid,
                np.broadcast_to(loc.material, okk.shape)[okk],
                np.broadcast_to(st, okk.shape + (3, 2))[okk],
            )
        )

    def _local(self, prim: Usd.Prim, label: str, tol: float) -> _Local | None:
        t = self.time
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            points = np.asarray(mesh.GetPointsAttr().Get(t) or [], dtype=np.float64).reshape(-1, 3)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t) or [], dtype=np.int64)
            indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t) or [], dtype=np.int64)
            holes = np.asarray(mesh.GetHoleIndicesAttr().Get(t) or [], dtype=np.int64)
            synthetic = False
        else:
            poly = shapes.tessellate(prim, t, tol)
            if poly is None:
                return None
            points, counts, indices, holes = poly.points, poly.counts, poly.indices, np.zeros(0, np.int64)
            synthetic = True
            self.tally.add("{n} implicit shape{s} (Sphere, Cube, Cylinder, Cone, Capsule, Plane) tessellated")
            if poly.capped:
                self.tally.add(
                    "{n} implicit shape{s} too large for their voxels: tessellation capped at "
                    f"{shapes.MAX_SEGMENTS} segments"
                )
        if len(points) == 0 or len(counts) == 0:
            return None
        if (
            counts.min() < 0
            or counts.sum() != len(indices)
            or (len(indices) and (indices.min() < 0 or indices.max() >= len(points)))
        ):
            _warn(self.warnings, f"{label}: invalid mesh topology (face counts or indices out of range); skipped")
            return None
        tri_fv, face_of = _triangulate(counts, holes)
        if len(tri_fv) == 0:
            return None
        tri = indices[tri_fv]
        gp = UsdGeom.Gprim(prim)
        left = gp.GetOrientationAttr().Get(t) == UsdGeom.Tokens.leftHanded
        if left:
            tri = tri[:, [0, 2, 1]]
            tri_fv = tri_fv[:, [0, 2, 1]]
        albedo, emission, mat, names = self._face_response(
            prim, len(counts), tri_fv, tri, face_of, len(points), synthetic
        )
        st = self._corner_st(prim, label, mat, names, tri_fv, tri, face_of, synthetic)
        scheme = str(UsdGeom.Mesh(prim).GetSubdivisionSchemeAttr().Get(t)) if not synthetic else "none"
        if scheme in ("catmullClark", "loop"):
            textured = bool(np.any(mat >= 0) and np.any(st))
            fv = None
            if textured:  # each face-vertex's coordinates, from the cage's triangle corners
                fv = np.zeros((len(indices), 2))
                fv[tri_fv.reshape(-1)] = st.reshape(-1, 2)
            refined = self._refine(UsdGeom.Mesh(prim), points, counts, indices, holes, scheme, tol, label, fv)
            if refined is not None:
                points, tri, parent, st_refined = refined
                if left:
                    tri = tri[:, [0, 2, 1]]
                first_tri = np.full(len(counts), -1)
                first_tri[face_of[::-1]] = np.arange(len(face_of))[::-1]  # first triangle of each face
                albedo, emission = albedo[first_tri[parent]], emission[first_tri[parent]]
                mat, st = mat[first_tri[parent]], st[first_tri[parent]]
                if st_refined is not None:
                    st = (st_refined[:, [0, 2, 1]] if left else st_refined).astype(np.float32)
                    if self._fv_rule(UsdGeom.Mesh(prim)) == "cornersPlus2":
                        self.tally.add(
                            "{n} textured subdivision surface{s} with faceVaryingLinearInterpolation "
                            "cornersPlus2 refined as cornersPlus1 (its rule for darts is not applied)"
                        )
        elif scheme not in ("none", "bilinear"):
            self.tally.add("{n} mesh{s} with an unknown subdivisionScheme baked as the control cage")
        double = bool(gp.GetDoubleSidedAttr().Get(t))
        return _Local(points, tri, albedo, emission, double, mat, st)

    def _fv_rule(self, mesh: UsdGeom.Mesh) -> str:
        """The mesh's faceVaryingLinearInterpolation (USD's fallback cornersPlus1; an unknown
        token reads as the fallback)."""
        rule = str(mesh.GetFaceVaryingLinearInterpolationAttr().Get(self.time) or "cornersPlus1")
        return rule if rule in subdiv.FV_RULES else "cornersPlus1"

    def _refine(self, mesh: UsdGeom.Mesh, points, counts, indices, holes, scheme, tol, label, fv=None):
        """(points, triangles, parent face per triangle, per-corner fv values (T, 3, C) or None)
        of the refined surface, or None; fv: (sum counts, C) face-varying values to carry."""
        t = self.time
        target_edge = 0.5 * tol / CHORD_FRACTION  # half the smallest voxel, local units
        if self.subdiv_level is not None:
            level = wanted = self.subdiv_level
        else:
            level = subdiv.auto_level(points, counts, indices, target_edge, MAX_SUBDIV_FACES)
            wanted = subdiv.auto_level(points, counts, indices, target_edge, np.inf)
        if level < wanted and self.subdiv_level is None:
            self.tally.add(
                f"{{n}} subdivision surface{{s}} held at level {level} by the {MAX_SUBDIV_FACES:,}-face "
                "budget (edges longer than half a voxel)"
            )
        if level <= 0:
            if self.subdiv_level is not None:
                self.tally.add("{n} subdivision surface{s} baked as the control cage (subdiv level 0)")
            elif wanted <= 0:
                self.tally.add("{n} subdivision surface{s} with cage edges under half a voxel baked as the cage")
            return None
        nv = len(points)
        ck, cs = subdiv.creases(
            mesh.GetCreaseIndicesAttr().Get(t) or [],
            mesh.GetCreaseLengthsAttr().Get(t) or [],
            mesh.GetCreaseSharpnessesAttr().Get(t) or [],
            nv,
        )
        cage = subdiv.refine(
            points,
            counts,
            indices,
            scheme,
            level,
            ck,
            cs,
            np.asarray(mesh.GetCornerIndicesAttr().Get(t) or [], np.int64),
            np.asarray(mesh.GetCornerSharpnessesAttr().Get(t) or [], np.float64),
            fv=fv,
            fv_rule=self._fv_rule(mesh) if fv is not None else "all",
        )
        keep = counts >= 3  # points and lines are not faces
        if len(holes):
            keep[holes[(holes >= 0) & (holes < len(counts))]] = False
        tri_fv, face_of = _triangulate(cage.counts, np.nonzero(~keep[cage.parent])[0])
        self.tally.add(f"{{n}} subdivision surface{{s}} ({scheme}) refined to level {level} and moved to the limit")
        corner_fv = None if cage.fv is None else cage.fv[tri_fv]
        return cage.points, cage.indices[tri_fv], cage.parent[face_of], corner_fv

    def _face_response(
        self,
        prim: Usd.Prim,
        nfaces: int,
        tri_fv: np.ndarray,
        tri: np.ndarray,
        face_of: np.ndarray,
        npoints: int,
        synthetic: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[int, str]]:
        """Per triangle: mean albedo (T, 3), mean emission (T, 3), material index (T,) (-1:
        constant) and the primvar name its textures read (one per bound material)."""
        ntri = len(tri)
        albedo = np.empty((ntri, 3))
        emission = np.zeros((ntri, 3))
        mat = np.full(ntri, -1, np.int32)
        names: dict[int, str] = {}
        resp = self.materials.bound(prim)
        if resp is None:
            albedo[:] = self._display_color(prim, nfaces, tri_fv, tri, face_of, npoints, synthetic)
        else:
            albedo[:], emission[:] = resp.albedo, resp.emission
            mat[:] = self._surface_id(resp, names)
        if synthetic:
            return albedo, emission, mat, names
        for subset in UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets():
            r = self.materials.bound(subset.GetPrim())
            if r is None:
                continue
            faces = np.asarray(subset.GetIndicesAttr().Get(self.time) or [], dtype=np.int64)
            in_subset = np.zeros(nfaces, bool)
            in_subset[faces[(faces >= 0) & (faces < nfaces)]] = True
            m = in_subset[face_of]
            albedo[m], emission[m] = r.albedo, r.emission
            mat[m] = self._surface_id(r, names)
        return albedo, emission, mat, names

    def _surface_id(self, resp: Response, names: dict[int, str]) -> int:
        """Index of a response's per-hit material in self.surfaces (-1: constant and opaque)."""
        if resp.material is None:
            return -1
        key = id(resp.material)
        if key not in self._surface_ids:
            self._surface_ids[key] = len(self.surfaces)
            self.surfaces.append(resp.material)
        i = self._surface_ids[key]
        names[i] = resp.varname
        return i

    def _corner_st(self, prim, label, mat, names, tri_fv, tri, face_of, synthetic) -> np.ndarray:
        """(T, 3, 2) per-corner texture coordinates of the triangles whose material has textures
        (the primvar each material reads, any interpolation, indexed or not); triangles whose
        prim lacks it fall back to the material's means (counted)."""
        st = np.zeros((len(tri), 3, 2), np.float32)
        for i, name in names.items():
            m = mat == i
            if not m.any() or not self.surfaces[i].needs_st:
                continue
            values = None if synthetic else self._primvar2(prim, name, tri_fv, tri, face_of)
            if values is None:
                mat[m] = self._mean_id(i)
                self.tally.add(f"{{n}} textured prim{{s}} without primvar {name!r}: textures taken as their mean")
                continue
            st[m] = values[m]
        return st

    def _mean_id(self, i: int) -> int:
        """A material like surfaces[i] with its textures at their means (opacity kept)."""
        src = self.surfaces[i]
        key = ("mean", i)
        if key not in self._surface_ids:
            self._surface_ids[key] = len(self.surfaces)
            self.surfaces.append(
                Material(Const(src.albedo.mean()), Const(src.emission.mean()), Const(src.opacity.mean()), src.threshold)
            )
        return self._surface_ids[key]

    def _primvar2(self, prim, name, tri_fv, tri, face_of) -> np.ndarray | None:
        """(T, 3, 2) corner values of a 2-component primvar (flattened when indexed), or None."""
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar(name)
        if not pv or not pv.HasValue():
            return None
        values = np.asarray(pv.ComputeFlattened(self.time) or [], dtype=np.float64)
        if values.size == 0 or values.size % 2:
            return None
        values = values.reshape(-1, 2)
        interp = pv.GetInterpolation()
        try:
            if interp == UsdGeom.Tokens.constant:
                out = np.broadcast_to(values[0], (len(tri), 3, 2))
            elif interp == UsdGeom.Tokens.uniform:
                out = np.broadcast_to(values[face_of][:, None], (len(tri), 3, 2))
            elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
                out = values[tri]
            else:  # faceVarying
                out = values[tri_fv]
        except IndexError:
            _warn(
                self.warnings,
                f"{prim.GetPath()}: primvars:{name} has the wrong length for its interpolation; "
                "textures taken as their mean",
            )
            return None
        return np.nan_to_num(out).astype(np.float32)

    def _display_color(self, prim, nfaces, tri_fv, tri, face_of, npoints, synthetic=False) -> np.ndarray:
        pv = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
        if not pv or not pv.HasValue():
            return np.array(DEFAULT_ALBEDO)
        values = np.asarray(pv.ComputeFlattened(self.time) or [], dtype=np.float64).reshape(-1, 3)
        if len(values) == 0:
            return np.array(DEFAULT_ALBEDO)
        interp = pv.GetInterpolation()
        try:
            if interp == UsdGeom.Tokens.constant or len(values) == 1 or synthetic:
                out = np.broadcast_to(values[0], (len(tri), 3))
            elif interp == UsdGeom.Tokens.uniform:
                out = values[face_of]
            elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
                out = values[tri].mean(axis=1)
            else:  # faceVarying
                out = values[tri_fv].mean(axis=1)
        except IndexError:
            _warn(self.warnings, f"{prim.GetPath()}: primvars:displayColor has the wrong length; using 0.18 grey")
            return np.array(DEFAULT_ALBEDO)
        return np.clip(np.nan_to_num(out), 0.0, 1.0)

    def arrays(self):
        if not self.parts:
            z3 = np.zeros((0, 3))
            return (
                z3,
                np.zeros((0, 3), np.int32),
                z3,
                z3,
                np.zeros(0, bool),
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                np.zeros((0, 3, 2), np.float32),
            )
        verts, tris, alb, emi, dbl, pid, mat, st = [], [], [], [], [], [], [], []
        offset = 0
        for wp, tri, a, e, d, p, m, s in self.parts:
            mat.append(m)
            st.append(s)
            verts.append(wp)
            tris.append(tri + offset)
            offset += len(wp)
            alb.append(a)
            emi.append(e)
            dbl.append(d)
            pid.append(p)
        return (
            np.concatenate(verts),
            np.concatenate(tris).astype(np.int32),
            np.concatenate(alb),
            np.concatenate(emi),
            np.concatenate(dbl),
            np.concatenate(pid),
            np.concatenate(mat),
            np.concatenate(st),
        )


def _renderable(prim: Usd.Prim, time) -> bool:
    img = UsdGeom.Imageable(prim)
    if img.ComputeVisibility(time) == UsdGeom.Tokens.invisible:
        return False
    return img.ComputePurpose() in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)


def _point_instancer(inst: UsdGeom.PointInstancer, xf: UsdGeom.XformCache, time, collector) -> None:
    """Every visible instance of every prototype mesh.  Instance transforms include the
    prototype root's own transform (USD's default); masked (invisibleIds / inactiveIds)
    instances are skipped."""
    world = gf_to_numpy(xf.GetLocalToWorldTransform(inst.GetPrim()))
    xforms = inst.ComputeInstanceTransformsAtTime(
        time, time, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
    )
    if xforms is None or len(xforms) == 0:
        return
    mats = np.array(xforms, dtype=np.float64).reshape(-1, 4, 4)
    proto_idx = np.asarray(inst.GetProtoIndicesAttr().Get(time) or [], dtype=np.int64)[: len(mats)]
    mask = np.asarray(inst.ComputeMaskAtTime(time) or [], dtype=bool)
    visible = mask if len(mask) == len(proto_idx) else np.ones(len(proto_idx), bool)
    protos = inst.GetPrototypesRel().GetTargets()
    stage = inst.GetPrim().GetStage()
    for p, target in enumerate(protos):
        root = stage.GetPrimAtPath(target)
        if not root:
            continue
        which = np.nonzero((proto_idx == p) & visible)[0]
        if len(which) == 0:
            continue
        for prim in Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
            if not _is_geometry(prim) or not _renderable_local(prim, root, time):
                continue
            rel = gf_to_numpy(xf.ComputeRelativeTransform(prim, root)[0])  # below the prototype root
            worlds = rel[None] @ mats[which] @ world[None]
            tail = str(prim.GetPath())[len(str(root.GetPath().GetParentPath())) :]
            collector.add_instances(
                UsdGeom.Gprim(prim),
                worlds,
                [f"{inst.GetPath()}[{i}]{tail}" for i in which],
                [str(prim.GetPath())] * len(which),
                key=_geometry_key(prim),
            )


def _renderable_local(prim, root, time) -> bool:
    """Visibility and purpose of a prototype's prim, ignoring ancestors above the prototype."""
    p = prim
    while p and p != root.GetParent():
        img = UsdGeom.Imageable(p)
        if img and img.GetVisibilityAttr().Get(time) == UsdGeom.Tokens.invisible:
            return False
        purpose = img.GetPurposeAttr().Get() if img else None
        if purpose in (UsdGeom.Tokens.proxy, UsdGeom.Tokens.guide):
            return False
        p = p.GetParent()
    return True


def _is_geometry(prim: Usd.Prim) -> bool:
    return prim.IsA(UsdGeom.Mesh) or shapes.is_implicit(prim)


def _geometry_key(prim: Usd.Prim) -> str:
    """Prims of one prototype share a key, so they are read and triangulated once.  The bound
    material is part of the key: an instance may bind its own (on the instance root)."""
    proto = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
    mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(UsdShade.Tokens.full)[1]
    return f"{proto.GetPath()}|{mat.GetPath() if mat else ''}"


def min_voxel_size(volumes: list[LightVolume]) -> float:
    """The smallest voxel edge of any volume (stage units); 0 with no volumes."""
    sizes = [float(np.min(v.axis_lengths() / np.array(v.resolution, np.float64))) for v in volumes]
    return min(sizes) if sizes else 0.0


def read_scene(
    stage: Usd.Stage,
    time=Usd.TimeCode.Default(),
    skip_point_light_volumes: bool = True,
    strict: bool = False,
    subdiv_level: int | None = None,
) -> Scene:
    """Extract meshes, implicit shapes, lights and light volumes from a composed stage at a time code.

    strict: composition errors (unloadable references or payloads, .mtlx documents) and missing
    textures are BakeErrors instead of warnings.  subdiv_level: refinement level of subdivision
    meshes (0: the control cage; None: automatic from the smallest voxel).  Curved implicit
    shapes are tessellated with a chord error of at most CHORD_FRACTION of the smallest voxel."""
    warnings: list[str] = []
    for msg in composition.check(stage, strict) + composition.layer_units(stage):
        _warn(warnings, msg)
    root = stage.GetRootLayer()
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (mpu > 0 and np.isfinite(mpu)):
        raise BakeError(f"{root.identifier}: metersPerUnit must be > 0, got {mpu}")
    up = str(UsdGeom.GetStageUpAxis(stage))
    xf = UsdGeom.XformCache(time)
    volumes: list[LightVolume] = []
    light_prims: list[Usd.Prim] = []
    geometry: list[tuple] = []  # deferred until the voxel size is known
    tally = Tally()
    ignored: dict[str, int] = {}
    it = iter(Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
    for prim in it:
        if schema.has_light_volume_api(prim):
            if schema.is_generated(prim):  # an earlier "lighting" bake's child: made again, never an input
                it.PruneChildren()
                continue
            volumes.append(read_volume(prim, xf, mpu))
            continue
        if prim.IsA(UsdGeom.PointInstancer):
            it.PruneChildren()
            if _renderable(prim, time):
                geometry.append(("instancer", prim))
            continue
        if prim.HasAPI(UsdLux.LightAPI):
            light_prims.append(prim)
            if not prim.IsA(UsdGeom.Mesh):  # a mesh light stays geometry (its light is not baked)
                continue
        if _is_geometry(prim):
            if _renderable(prim, time):
                geometry.append(("gprim", prim))
        elif prim.IsA(UsdGeom.Gprim) and _renderable(prim, time):
            ignored[prim.GetTypeName()] = ignored.get(prim.GetTypeName(), 0) + 1
    voxel = min_voxel_size(volumes)
    if voxel <= 0:  # no volumes (a preview): a fraction of the stage's bounds
        box = (
            UsdGeom.BBoxCache(time, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render])
            .ComputeWorldBound(stage.GetPseudoRoot())
            .ComputeAlignedRange()
        )
        voxel = float(np.linalg.norm(np.array(box.GetSize()))) / 200.0 if not box.IsEmpty() else 0.0
    collector = _MeshCollector(
        stage, time, warnings, CHORD_FRACTION * voxel, strict, subdiv_level, composition.mtlx_arcs(stage), tally
    )
    for kind, prim in geometry:
        if kind == "instancer":
            _point_instancer(UsdGeom.PointInstancer(prim), xf, time, collector)
        else:
            key = _geometry_key(prim) if prim.IsInstanceProxy() else None
            collector.add(
                UsdGeom.Gprim(prim), gf_to_numpy(xf.GetLocalToWorldTransform(prim)), str(prim.GetPath()), key=key
            )
    for name, n in ignored.items():
        tally.add(f"{{n}} {name} prim{{s}} ignored (not a mesh or implicit shape)", n)
    verts, tris, alb, emi, dbl, pid, mat, st = collector.arrays()
    origin = _bake_origin(volumes, verts)
    lights: list[Light] = []
    for prim in light_prims:
        if skip_point_light_volumes and schema.has_point_light_volume_api(prim) and not prim.IsInstanceProxy():
            continue  # packed for run time instead (pointlights.pack_stage)
        if not _renderable(prim, time):
            continue
        _warn_negative_sizes(prim, time, warnings)
        light = read_light(prim, xf, time, lambda attr, owner: _light_texture(attr, owner, warnings))
        if light is None:
            if not (prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.BoundableLightBase) or prim.IsA(UsdLux.DistantLight)):
                _warn(
                    warnings,
                    f"{prim.GetPath()}: light type {prim.GetTypeName() or 'LightAPI'} is not supported; ignored",
                )
            continue
        if isinstance(light, AreaLight) and light.texture_averaged:
            tally.add("{n} RectLight texture{s} read as the mean colour (not resolved over the light)", 1)
        if not np.any(light.radiance > 0):
            continue
        if (
            light.link is not None
            and not any(light.illuminates(v.path) for v in volumes)
            and not any(light.illuminates(p) for p in collector.link_paths)
        ):
            continue
        light.translate(origin)
        if _faces_away(light, verts - origin, volumes, origin):
            log.info("%s: culled (its emitting side faces away from all geometry and volumes)", light.path)
            continue
        lights.append(light)
    scene = Scene(
        origin,
        verts - origin,
        tris,
        alb,
        emi,
        dbl,
        pid,
        collector.prim_paths,
        lights,
        volumes,
        mpu,
        up,
        warnings,
        collector.link_paths,
        tally.lines(),
    )
    if np.any(mat >= 0):
        scene.surface = SurfaceSet(collector.surfaces, mat, st, scene.vertices, scene.triangles, voxel)
    floor = 1e-4 * scene.extent()
    for light in lights:
        if isinstance(light, PointLight):
            light.min_distance = max(light.min_distance, floor)
    return scene


def _faces_away(light: Light, verts: np.ndarray, volumes: list[LightVolume], origin: np.ndarray) -> bool:
    """True for a one-sided rect or disk light whose emitting side sees nothing to light: every
    corner of the bounds of the geometry and the volumes lies behind its plane."""
    if not isinstance(light, AreaLight) or light.shape == "cylinder":
        return False
    pts = [verts] if len(verts) else []
    unit = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    pts += [unit @ v.world[:3, :3] + v.world[3, :3] - origin for v in volumes]
    if not pts:
        return False
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    corners = np.array([[a[0], b[1], c[2]] for a in (lo, hi) for b in (lo, hi) for c in (lo, hi)])
    n = -np.cross(light.ex, light.ey)
    return bool(np.all((corners - light.centre) @ n <= 0))


def _bake_origin(volumes: list[LightVolume], verts: np.ndarray) -> np.ndarray:
    """The bake frame's origin (world): the centre of the geometry's bounds, else of the volumes'
    centres (never both: adding a volume must not move the frame of the others)."""
    if len(verts):
        return 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    if volumes:
        centres = np.array([v.world[3, :3] for v in volumes])
        return 0.5 * (centres.min(axis=0) + centres.max(axis=0))
    return np.zeros(3)
