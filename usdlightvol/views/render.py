"""Cameras, Embree primary rays and a path-traced reference for previews.

A `Camera` follows USD's conventions: it looks down its local -Z with +Y up, `to_world` is
its local-to-world matrix (row vectors, p_world = [p, 1] @ M) and the image window is given
on the plane z = -1 (perspective: tangents of the half angles, offsets included) or in camera
units (orthographic).  Pixels are row-major from the top-left corner; pixel (x, y) covers
[x, x+1) x [y, y+1) and its ray passes through the centre.

`primary_hits` shoots one ray per pixel at the scene (positions come back in WORLD space:
the scene itself lives in the bake frame, world - scene.origin).  `path_traced_irradiance`
estimates E/pi at surface points with the bake's own machinery (ProbeIntegrator: light
sampling with shadow rays, cosine-sampled paths, unbounded bounces with Russian roulette),
so a preview can be compared with what the bake should have produced.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from pxr import Gf, Usd, UsdGeom

from usdlightvol.errors import BakeError
from usdlightvol.lights.area import AreaLight
from usdlightvol.numeric import sampling
from usdlightvol.scene.scene import Scene, read_scene
from usdlightvol.transport.integrator import PATHS_PER_CHUNK, ProbeIntegrator
from usdlightvol.transport.trace import Tracer, offset_along, offset_origin
from usdlightvol.usd.volumes import gf_to_numpy

MAX_CULL_LAYERS = 8  # back faces a primary ray may pass through (culled, as usdview does)


# --------------------------------------------------------------------------------------------
# Cameras


@dataclass
class Camera:
    """A pinhole (or orthographic) camera.  Lengths are stage units."""

    to_world: np.ndarray  # (4, 4) camera -> world, row-vector convention
    window: np.ndarray  # (4,) left, right, bottom, top of the image window (see module doc)
    near: float  # clipping range along the view axis, camera units
    far: float
    size: tuple[int, int]  # (W, H) pixels
    orthographic: bool = False
    path: str | None = None  # the camera prim this came from, if any

    @property
    def position(self) -> np.ndarray:
        """(3,) world position of the eye."""
        return self.to_world[3, :3].copy()

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit world view direction (camera -Z)."""
        f = -self.to_world[2, :3]
        return f / np.linalg.norm(f)

    def _window_points(self, px: np.ndarray) -> np.ndarray:
        """(N, 2) continuous pixel coordinates -> (N, 2) window coordinates."""
        W, H = self.size
        left, right, bottom, top = self.window
        wx = left + px[:, 0] / W * (right - left)
        wy = top - px[:, 1] / H * (top - bottom)
        return np.stack([wx, wy], axis=1)

    def rays(self, px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World rays (origins on the near plane, unit directions, lengths to the far plane)
        through continuous pixel coordinates px (N, 2), by default every pixel centre (H*W)."""
        if px is None:
            W, H = self.size
            y, x = np.mgrid[0:H, 0:W]
            px = np.stack([x.ravel() + 0.5, y.ravel() + 0.5], axis=1).astype(np.float64)
        w = self._window_points(np.asarray(px, np.float64))
        m3, t = self.to_world[:3, :3], self.to_world[3, :3]
        n = len(w)
        if self.orthographic:
            near_c = np.column_stack([w, np.full(n, -self.near)])
            far_c = np.column_stack([w, np.full(n, -self.far)])
        else:
            dc = np.column_stack([w, -np.ones(n)])
            near_c, far_c = dc * self.near, dc * self.far
        o = near_c @ m3 + t
        seg = (far_c - near_c) @ m3
        length = np.linalg.norm(seg, axis=1)
        return o, seg / length[:, None], length

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> (continuous pixel coordinates (N, 2) [x right, y down],
        depth along the view axis in camera units (N,); behind the eye: depth <= 0)."""
        p = np.asarray(points, np.float64).reshape(-1, 3)
        pc = (p - self.to_world[3, :3]) @ np.linalg.inv(self.to_world[:3, :3])
        depth = -pc[:, 2]
        if self.orthographic:
            w = pc[:, :2]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                w = pc[:, :2] / depth[:, None]
        W, H = self.size
        left, right, bottom, top = self.window
        x = (w[:, 0] - left) / (right - left) * W
        y = (top - w[:, 1]) / (top - bottom) * H
        return np.stack([x, y], axis=1), depth

    def pixel_index(self, points: np.ndarray) -> np.ndarray:
        """(N,) flat pixel index (y * W + x) of world points, -1 when outside the image or clipped."""
        px, depth = self.project(points)
        W, H = self.size
        ok = np.all(np.isfinite(px), axis=1) & (depth >= self.near) & (depth <= self.far)
        ix = np.floor(np.where(ok, px[:, 0], -1)).astype(np.int64)
        iy = np.floor(np.where(ok, px[:, 1], -1)).astype(np.int64)
        ok &= (ix >= 0) & (ix < W) & (iy >= 0) & (iy < H)
        return np.where(ok, iy * W + ix, -1)

    def to_gf(self) -> Gf.Camera:
        """The equivalent Gf.Camera (focal length 50, apertures in its tenth-of-a-unit convention)."""
        left, right, bottom, top = (float(v) for v in self.window)
        m = Gf.Matrix4d(*[list(map(float, r)) for r in self.to_world])
        if self.orthographic:
            s = 1.0 / Gf.Camera.APERTURE_UNIT
            return Gf.Camera(
                m,
                Gf.Camera.Orthographic,
                (right - left) * s,
                (top - bottom) * s,
                (right + left) / 2 * s,
                (top + bottom) / 2 * s,
                50.0,
                Gf.Range1f(self.near, self.far),
            )
        f = 50.0
        return Gf.Camera(
            m,
            Gf.Camera.Perspective,
            (right - left) * f,
            (top - bottom) * f,
            (right + left) / 2 * f,
            (top + bottom) / 2 * f,
            f,
            Gf.Range1f(self.near, self.far),
        )


def _fit_window(half_w: float, half_h: float, aspect: float) -> tuple[float, float]:
    """Enlarge one half-extent so the window has aspect W/H = aspect and contains the original
    (USD's CameraUtil 'Fit' policy)."""
    if half_w / half_h > aspect:
        return half_w, half_w / aspect
    return half_h * aspect, half_h


def camera_from_gf(cam: Gf.Camera, size: tuple[int, int], path: str | None = None) -> Camera:
    """A Camera from a Gf.Camera (apertures conformed to the image aspect by fitting)."""
    W, H = (int(v) for v in size)
    if W < 1 or H < 1:
        raise BakeError(f"image size must be at least 1x1, got {W}x{H}")
    ortho = cam.projection == Gf.Camera.Orthographic
    ha, va = float(cam.horizontalAperture), float(cam.verticalAperture)
    ho, vo = float(cam.horizontalApertureOffset), float(cam.verticalApertureOffset)
    if ortho:
        scale = Gf.Camera.APERTURE_UNIT  # apertures are tenths of a scene unit
    else:
        focal = float(cam.focalLength)
        if not focal > 0:
            raise BakeError(f"{path or 'camera'}: focal length must be > 0, got {focal}")
        scale = 1.0 / focal  # window on the plane z = -1
    if not (ha > 0 and va > 0):
        raise BakeError(f"{path or 'camera'}: apertures must be > 0, got {ha} x {va}")
    hw, hh = _fit_window(ha / 2 * scale, va / 2 * scale, W / H)
    cx, cy = ho * scale, vo * scale
    clip = cam.clippingRange
    near, far = float(clip.min), float(clip.max)
    if not (0 <= near < far):
        raise BakeError(f"{path or 'camera'}: clipping range must satisfy 0 <= near < far, got {near}, {far}")
    m = gf_to_numpy(cam.transform)
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-300:
        raise BakeError(f"{path or 'camera'}: camera transform is not invertible")
    return Camera(m, np.array([cx - hw, cx + hw, cy - hh, cy + hh]), near, far, (W, H), ortho, path)


def camera_from_prim(stage: Usd.Stage, prim_path: str, size: tuple[int, int], time=Usd.TimeCode.Default()) -> Camera:
    """The Camera of a UsdGeom.Camera prim at a time code (focal length, apertures and their
    offsets, clipping range, projection, world transform), conformed to size = (W, H)."""
    prim = stage.GetPrimAtPath(prim_path)
    if not prim:
        raise BakeError(f"{prim_path}: no such prim")
    if not prim.IsA(UsdGeom.Camera):
        raise BakeError(f"{prim_path}: not a UsdGeom.Camera (it is {prim.GetTypeName() or 'typeless'})")
    return camera_from_gf(UsdGeom.Camera(prim).GetCamera(time), size, str(prim.GetPath()))


def look_at(
    eye,
    target,
    up=(0.0, 1.0, 0.0),
    vertical_fov: float = 40.0,
    size: tuple[int, int] = (320, 240),
    near: float | None = None,
    far: float | None = None,
) -> Camera:
    """A perspective camera at eye (world) looking at target, vertical field of view in degrees.
    near/far default to 1e-4 and 1e4 times the eye-target distance."""
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    f = target - eye
    dist = float(np.linalg.norm(f))
    if not dist > 0:
        raise BakeError("look_at: eye and target coincide")
    f /= dist
    r = np.cross(f, up)
    if np.linalg.norm(r) < 1e-9:  # looking along up: any perpendicular will do
        r = np.cross(f, np.roll(up, 1))
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3], m[3, :3] = r, u, -f, eye
    W, H = (int(v) for v in size)
    th = np.tan(np.radians(vertical_fov) / 2)
    hw, hh = th * W / H, th
    return Camera(
        m,
        np.array([-hw, hw, -hh, hh]),
        near if near is not None else 1e-4 * dist,
        far if far is not None else 1e4 * dist,
        (W, H),
    )


# --------------------------------------------------------------------------------------------
# Primary rays


@dataclass
class PrimaryHits:
    """Per pixel (flat, row-major, H*W entries); world-space positions."""

    size: tuple[int, int]  # (W, H)
    mask: np.ndarray  # (P,) bool: a surface was hit (within the clipping range)
    points: np.ndarray  # (P, 3) world hit points (0 where ~mask)
    normals: np.ndarray  # (P, 3) unit geometric normals facing the camera
    triangles: np.ndarray  # (P,) scene triangle index (-1 where ~mask)
    albedo: np.ndarray  # (P, 3)
    emission: np.ndarray  # (P, 3) emitted radiance of the surface (nits)
    distance: np.ndarray  # (P,) ray length from the near plane (inf where ~mask)
    directions: np.ndarray  # (P, 3) unit ray directions
    light: np.ndarray  # (P, 3) radiance of a UsdLux light seen in front of the surface
    light_mask: np.ndarray  # (P,) bool: a visible light covers the pixel
    background: np.ndarray  # (P, 3) dome radiance along rays that hit nothing
    through_culled: np.ndarray  # (P,) bool: the ray passed through a culled back face

    def image(self, values: np.ndarray) -> np.ndarray:
        """Reshape per-pixel values (P, ...) to (H, W, ...)."""
        W, H = self.size
        return np.asarray(values).reshape(H, W, *np.asarray(values).shape[1:])


def _trace_visible(
    scene: Scene, tracer: Tracer, normals: np.ndarray, o: np.ndarray, d: np.ndarray, tmax: np.ndarray, cull: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest hits (triangle, distance) in the bake frame, passing through back faces of
    single-sided triangles when cull is set; misses: (-1, inf).  Third result: (N,) bool, the
    ray passed through at least one culled face."""
    n = len(o)
    tri = np.full(n, -1, np.int64)
    dist = np.full(n, np.inf)
    culled = np.zeros(n, bool)
    todo = np.arange(n)
    start = np.zeros(n)  # distance already travelled
    oo = o.copy()
    for _ in range(MAX_CULL_LAYERS if cull else 1):
        if not len(todo):
            break
        h = tracer.closest(oo[todo], d[todo])
        t_tot = start[todo] + h.t
        hit = h.hit & (t_tot <= tmax[todo])
        if not hit.any():
            break
        idx, prim, tt = todo[hit], h.prim[hit], t_tot[hit]
        ng = normals[prim]
        back = (np.einsum("ij,ij->i", ng, d[idx]) >= 0) & ~scene.double_sided[prim]
        keep = ~back if cull else np.ones(len(idx), bool)
        tri[idx[keep]], dist[idx[keep]] = prim[keep], tt[keep]
        todo = idx[~keep]
        culled[todo] = True
        if len(todo):  # continue past the culled face
            x = o[todo] + d[todo] * tt[~keep][:, None]
            oo[todo] = offset_origin(x, normals[prim[~keep]], d[todo], tracer.epsilon)
            start[todo] = np.einsum("ij,ij->i", oo[todo] - o[todo], d[todo])
    return tri, dist, culled


def _refine(
    scene: Scene, normals: np.ndarray, tri: np.ndarray, o: np.ndarray, d: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Hit points recomputed in float64 on their triangles' planes (Embree's t is float32),
    so points on surfaces that coincide with a volume face stay on the face exactly."""
    v0 = scene.vertices[scene.triangles[tri, 0]]
    n = normals[tri]
    denom = np.einsum("ij,ij->i", d, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        tp = np.einsum("ij,ij->i", v0 - o, n) / denom
    ok = np.isfinite(tp) & (np.abs(tp - t) <= 1e-3 * np.maximum(t, 1.0))
    return o + d * np.where(ok, tp, t)[:, None]


def light_hits(
    scene: Scene, o: np.ndarray, d: np.ndarray, tmax: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """UsdLux lights seen directly along rays (bake frame): rect and disk lights from their
    emitting side and sphere lights, where they emit toward the ray (shaping); (hit (N,) bool,
    distance (N,), radiance (N, 3)).  Point, distant, cylinder and dome lights are not drawn."""
    n = len(o)
    best = np.asarray(tmax, np.float64).copy()
    rad = np.zeros((n, 3))
    hit = np.zeros(n, bool)
    for light in scene.sampled_lights:
        if not light.hittable or (isinstance(light, AreaLight) and light.shape == "cylinder"):
            continue
        t, r = light.hit(o, d)  # the one light interface (lights.py)
        ok = (t < best) & (r.max(axis=1) > 0)  # a light dark toward the camera is not drawn
        if ok.any():
            best[ok], rad[ok], hit[ok] = t[ok], r[ok], True
    return hit, np.where(hit, best, np.inf), rad


def primary_hits(
    scene: Scene, tracer: Tracer, camera: Camera, cull_backfaces: bool = True, show_lights: bool = True
) -> PrimaryHits:
    """One ray per pixel centre.  Back faces of single-sided meshes are culled (as usdview's
    Storm and game engines draw them) unless cull_backfaces is False, in which case they are
    hits like any other.  Lights (see light_hits) in front of the first surface are reported
    in `light` / `light_mask`; rays that miss everything see the dome lights."""
    o_w, d, length = camera.rays()
    o = o_w - scene.origin
    P = len(o)
    normals = scene.normals() if len(scene.triangles) else np.zeros((0, 3))
    if tracer.empty:
        tri, dist, culled = np.full(P, -1, np.int64), np.full(P, np.inf), np.zeros(P, bool)
    else:
        tri, dist, culled = _trace_visible(scene, tracer, normals, o, d, length, cull_backfaces)
    mask = tri >= 0
    t = np.where(mask, tri, 0)
    pts = np.zeros((P, 3))
    nrm = np.zeros((P, 3))
    alb = np.zeros((P, 3))
    emi = np.zeros((P, 3))
    if mask.any():
        m = np.nonzero(mask)[0]
        pts[m] = _refine(scene, normals, t[m], o[m], d[m], dist[m]) + scene.origin
        ng = normals[t[m]]
        nrm[m] = np.where((np.einsum("ij,ij->i", ng, d[m]) < 0)[:, None], ng, -ng)
        b1, b2 = scene.barycentrics(t[m], pts[m] - scene.origin)
        alb[m], emi[m] = scene.albedo_at(t[m], b1, b2), scene.emission_at(t[m], b1, b2)
    if show_lights:
        lmask, _, lrad = light_hits(scene, o, d, np.where(mask, dist, length))
    else:
        lmask, lrad = np.zeros(P, bool), np.zeros((P, 3))
    bg = np.zeros((P, 3))
    miss = ~mask & ~lmask
    for dome in scene.dome:
        if miss.any():
            bg[miss] += dome.radiance_along(d[miss])
    return PrimaryHits(
        camera.size,
        mask,
        pts,
        nrm,
        np.where(mask, tri, -1),
        alb,
        emi,
        np.where(mask, dist, np.inf),
        d,
        lrad,
        lmask,
        bg,
        culled,
    )


# --------------------------------------------------------------------------------------------
# Automatic framing of the light volumes


def _volume_boxes(scene: Scene) -> np.ndarray:
    """(V, 2, 3) world-space axis-aligned bounds of each light volume."""
    c = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    boxes = []
    for vol in scene.volumes:
        w = c @ vol.world[:3, :3] + vol.world[3, :3]
        boxes.append([w.min(axis=0), w.max(axis=0)])
    return np.array(boxes, np.float64).reshape(-1, 2, 3)


def in_volumes(scene: Scene, world_points: np.ndarray, margin: float = 0.02) -> np.ndarray:
    """(N,) bool: the points lie in some volume (local |x| <= 0.5 + margin)."""
    inside = np.zeros(len(world_points), bool)
    for vol in scene.volumes:
        inv = np.linalg.inv(vol.world)
        local = world_points @ inv[:3, :3] + inv[3, :3]
        inside |= np.all(np.abs(local) <= 0.5 + margin, axis=1)
    return inside


def _candidates(box: np.ndarray, up: int, size: tuple[int, int]) -> list[tuple[Camera, float, bool]]:
    """(camera, preference bonus, inside?) views of a box: from outside each side face looking
    horizontally at the centre with the face filling the frame; four elevated three-quarter
    views from outside; and from just inside each side face toward the opposite face, level
    and from high up looking down at its bottom edge."""
    lo, hi = box
    centre, ext = (lo + hi) / 2, np.maximum(hi - lo, 1e-9)
    up_v = np.eye(3)[up]
    horiz = [a for a in range(3) if a != up]
    W, H = size
    out: list[tuple[Camera, float, bool]] = []
    fov = 40.0
    tan_v = np.tan(np.radians(fov / 2))
    radius = 0.5 * float(np.linalg.norm(ext))
    for a in horiz:
        b = horiz[1] if a == horiz[0] else horiz[0]
        for s in (1.0, -1.0):
            # outside: the face (ext[b] wide, ext[up] high) just fills the frame (cropped)
            gap = min(0.5 * ext[up] / tan_v, 0.5 * ext[b] / (tan_v * W / H))
            eye = centre.copy()
            eye[a] += s * (0.5 * ext[a] + gap)
            out.append((look_at(eye, centre, up_v, fov, size, near=1e-3 * gap), 0.05, False))
            # inside: near this face, the far face filling ~60% of the frame
            eye = centre.copy()
            eye[a] += s * 0.49 * ext[a]
            target = eye.copy()
            target[a] = centre[a] - s * 0.5 * ext[a]
            depth, k = 0.99 * ext[a], 0.6
            tv = max(0.5 * ext[up] / (k * depth), 0.5 * ext[b] / (k * depth) * H / W)
            fv = float(np.clip(np.degrees(2 * np.arctan(tv)), 30.0, 100.0))
            out.append((look_at(eye, target, up_v, fv, size, near=1e-4 * depth), 0.01 * ext[a] / ext.max(), True))
            # inside, from high up: looking down at the far bottom edge
            eye[up] = centre[up] + 0.45 * ext[up]
            target[up] = lo[up]
            out.append((look_at(eye, target, up_v, fv, size, near=1e-4 * depth), 0.02 * ext[a] / ext.max(), True))
    half = min(np.radians(fov / 2), np.arctan(tan_v * W / H))
    dist = radius / np.sin(half)
    for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        v = np.zeros(3)
        v[horiz[0]], v[horiz[1]], v[up] = sa, sb, np.sqrt(2.0) * np.tan(np.radians(30))
        eye = centre + dist * v / np.linalg.norm(v)
        out.append((look_at(eye, centre, up_v, fov, size, near=max(dist - 2 * radius, 1e-4 * dist)), 0.03, False))
    return out


CLEARANCE = 0.03  # the automatic camera keeps this fraction of the framed box's diagonal from geometry
CLEARANCE_RAYS = 96  # directions that measure it
CLEARANCE_STEPS = 8  # moves forward (each one clearance) tried before a candidate is dropped


def _sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors on a Fibonacci spiral (deterministic, near-uniform)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def eye_clearance(scene: Scene, tracer: Tracer, eye_world: np.ndarray) -> tuple[float, bool]:
    """(distance from a world point to the nearest surface over CLEARANCE_RAYS directions,
    whether the point is inside geometry: most directions first meet a single-sided back face)."""
    d = _sphere_directions(CLEARANCE_RAYS)
    o = np.broadcast_to(np.asarray(eye_world, np.float64) - scene.origin, d.shape)
    hits = tracer.closest(np.ascontiguousarray(o), d)
    if not hits.hit.any():
        return np.inf, False
    tri = hits.prim[hits.hit]
    back = (np.einsum("ij,ij->i", scene.normals()[tri], d[hits.hit]) > 0) & ~scene.double_sided[tri]
    return float(hits.t[hits.hit].min()), bool(back.sum() > 0.5 * len(d))


SPREAD_CELLS = 8  # cells per axis of the framed box in which the automatic camera counts what it sees
COVERED = 0.5  # the fraction of its frame showing the volume's contents past which a view scores no more
VARIED = 0.75  # the fraction of the best candidate's cells past which a view scores no more


def _spread(points_world: np.ndarray, box: np.ndarray) -> int:
    """How many of the box's SPREAD_CELLS^3 cells the points (world, (N, 3)) fall in."""
    if not len(points_world):
        return 0
    lo, hi = box
    q = np.floor((points_world - lo) / np.maximum(hi - lo, 1e-12) * SPREAD_CELLS).astype(np.int64)
    q = np.clip(q, 0, SPREAD_CELLS - 1)
    return int(len(np.unique((q[:, 0] * SPREAD_CELLS + q[:, 1]) * SPREAD_CELLS + q[:, 2])))


def _clear_of_geometry(cam: Camera, scene: Scene, tracer: Tracer, clearance: float) -> Camera | None:
    """The candidate, moved forward along its view until its eye is at least `clearance`
    from every surface and outside all geometry; None when CLEARANCE_STEPS moves do not do it."""
    for step in range(CLEARANCE_STEPS + 1):
        m = cam.to_world.copy()
        m[3, :3] = cam.position + cam.forward * clearance * step
        dist, inside = eye_clearance(scene, tracer, m[3, :3])
        if dist >= clearance and not inside:
            near = max(cam.near - clearance * step, 1e-4 * clearance) if step else cam.near
            return Camera(m, cam.window, near, cam.far, cam.size, cam.orthographic, cam.path)
    return None


def auto_camera(
    scene_or_stage: Scene | Usd.Stage, size: tuple[int, int] = (320, 240), tracer: Tracer | None = None
) -> Camera:
    """A camera that shows the light volumes' contents.  Candidates (for the volumes' union
    bounds, and inside views also for the four largest volumes): from outside each side face
    looking horizontally at the centre, four elevated three-quarter views, and from just
    inside each side face toward the opposite face (level, and from high up looking down).  Each
    is rendered 48 pixels wide and scored by the fraction of pixels that see, without looking
    through a culled back face, a front face inside a volume (up to COVERED), plus how many of
    the box's SPREAD_CELLS^3 cells those hits fall in (relative to the best candidate's count, up
    to VARIED of it: a close-up that fills the frame with one surface sees few); small bonuses
    prefer outside views, then looking down the long axis.
    So an open-fronted box (the Cornell box) is shot through its opening, a closed room from
    inside.  With no volumes the geometry's bounds are framed instead.  No candidate's eye
    starts inside geometry or nearer to a surface than CLEARANCE x the box diagonal: it is
    moved forward along its view until clear, or dropped."""
    scene = read_scene(scene_or_stage) if isinstance(scene_or_stage, Usd.Stage) else scene_or_stage
    tracer = tracer or Tracer(scene.vertices, scene.triangles, scene.surface)
    up = {"Y": 1, "Z": 2}.get(scene.up_axis, 1)
    boxes = _volume_boxes(scene)
    if len(boxes) == 0:
        if not len(scene.vertices):
            raise BakeError("nothing to frame: the stage has no light volumes and no geometry")
        v = scene.vertices + scene.origin
        boxes = np.array([[v.min(axis=0), v.max(axis=0)]])
    union = np.array([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])
    largest = boxes[np.argsort(-np.prod(boxes[:, 1] - boxes[:, 0], axis=1))[:4]]
    cands = _candidates(union, up, size)
    for box in largest:
        if not np.allclose(box, union):
            cands += [c for c in _candidates(box, up, size) if c[2]]
    W, H = size
    probe = (48, max(1, int(round(48 * H / W))))  # same aspect, so the same window
    clearance = CLEARANCE * float(np.linalg.norm(union[1] - union[0]))
    clear = [
        (c, bonus, ins)
        for c, bonus, ins in ((_clear_of_geometry(c, scene, tracer, clearance), b, i) for c, b, i in cands)
        if c is not None
    ]
    if clear:
        cands = clear
    seen = []  # per candidate: (fraction of good pixels, distinct SPREAD_CELLS^3 cells their hits fall in)
    for cam, _bonus, _inside in cands:
        small = Camera(cam.to_world, cam.window, cam.near, cam.far, probe, cam.orthographic)
        hits = primary_hits(scene, tracer, small, show_lights=False)
        good = hits.mask & ~hits.through_culled
        if len(scene.volumes) and good.any():
            good[good] = in_volumes(scene, hits.points[good])
        seen.append((float(good.mean()), _spread(hits.points[good] + scene.origin, union)))
    most = max(max(n for _, n in seen), 1)
    best, best_score = None, -np.inf
    for (cam, bonus, _inside), (covered, cells) in zip(cands, seen):
        # enough of the frame covered (past COVERED, more counts no more) and varied: a close-up
        # that fills the frame with one surface sees few cells
        score = min(covered / COVERED, 1.0) + min(cells / (VARIED * most), 1.0) + bonus
        if score > best_score:
            best, best_score = cam, score
    if best is None:  # not reached: every candidate scores above -inf
        raise BakeError("nothing to frame: no camera candidate")
    return best


# --------------------------------------------------------------------------------------------
# Path-traced reference


def path_traced_irradiance(
    scene: Scene,
    tracer: Tracer,
    points: np.ndarray,
    normals: np.ndarray,
    samples: int = 256,
    seed: int = 0,
    triangles: np.ndarray | None = None,
    threads: int | None = None,
    return_variance: bool = False,
):
    """(N, 3) E(n)/pi (the quantity L0 + dot(L1, n) approximates) at WORLD surface points with
    unit normals, by Monte Carlo through the bake's own integrator (ProbeIntegrator.gather):
    per point `samples` light samples and `samples` cosine-distributed paths, MIS at every
    vertex, unbounded depth with Russian roulette.
    `triangles` (N,) names the surface each point lies on, for light linking (None: every
    light reaches every point).  Deterministic for a seed.  With return_variance, also the
    (N, 3) variance of each estimate (per-path variance / samples)."""
    pts = np.asarray(points, np.float64).reshape(-1, 3) - scene.origin
    nrm = np.asarray(normals, np.float64).reshape(-1, 3)
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    n, s = len(pts), max(1, int(samples))
    out = np.zeros((n, 3))
    var = np.zeros((n, 3))
    if n == 0:
        return (out, var) if return_variance else out
    integ = ProbeIntegrator(scene, tracer, s, seed, threads)
    prims = np.full(n, -1, np.int64) if triangles is None else scene.prim_of[np.asarray(triangles, np.int64)]
    table = sampling.sobol_table(s, 5, seed)
    per_chunk = max(1, PATHS_PER_CHUNK // s)
    chunks = [(i, slice(a, min(a + per_chunk, n))) for i, a in enumerate(range(0, n, per_chunk))]

    def work(item):
        ci, sl = item
        rng = np.random.default_rng([seed, 0x5E1F, ci])
        tracer.salt(seed, 0x5E1F, ci)  # its cut-out / transparency numbers
        x, ns = pts[sl], nrm[sl]
        o = offset_along(x, ns, tracer.epsilon)
        m = len(x)
        u = sampling.shifted(table, rng.random((m, 5)))
        c = integ.gather(np.repeat(o, s, axis=0), np.repeat(ns, s, axis=0), np.repeat(prims[sl], s), u, rng)
        c = c.reshape(m, s, 3)
        out[sl] = c.mean(axis=1)
        if s > 1:
            var[sl] = c.var(axis=1, ddof=1) / s

    nthreads = threads or os.cpu_count() or 1
    if nthreads > 1 and len(chunks) > 1:
        with ThreadPoolExecutor(nthreads) as pool:
            list(pool.map(work, chunks))
    else:
        for ch in chunks:
            work(ch)
    return (out, var) if return_variance else out


def path_traced_radiance(
    scene: Scene,
    tracer: Tracer,
    points: np.ndarray,
    normals: np.ndarray,
    samples: int = 256,
    seed: int = 0,
    *,
    triangles: np.ndarray | None = None,
    albedo: np.ndarray | None = None,
    emission: np.ndarray | None = None,
    threads: int | None = None,
    return_variance: bool = False,
):
    """(N, 3) outgoing radiance (nits) of diffuse surfaces at WORLD points:
    emission + albedo * E/pi (see path_traced_irradiance).  albedo and emission default to
    those of `triangles` (required when either is omitted).  With return_variance, also the
    (N, 3) variance of the estimate."""
    if albedo is None or emission is None:
        if triangles is None:
            raise BakeError("path_traced_radiance needs triangles= or both albedo= and emission=")
        tri = np.asarray(triangles, np.int64)
        b1, b2 = scene.barycentrics(tri, np.asarray(points, np.float64) - scene.origin)
        albedo = scene.albedo_at(tri, b1, b2) if albedo is None else albedo
        emission = scene.emission_at(tri, b1, b2) if emission is None else emission
    albedo = np.asarray(albedo, np.float64)
    e, var = path_traced_irradiance(scene, tracer, points, normals, samples, seed, triangles, threads, True)
    radiance = np.asarray(emission, np.float64) + albedo * e
    return (radiance, albedo**2 * var) if return_variance else radiance
