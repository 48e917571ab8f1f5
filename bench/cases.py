"""The scenes and closed forms the benches share with the tests (the one copy: a bench imports
only the package and its own folder; the tests load this module by its path through
tests/support/bench.py): the hard cases of ray offsets, adaptive sampling and validity
(tests/transport/test_offsets.py, test_adaptive_sampling.py, test_validity.py), the shadow-mask
occluders (tests/pipeline/test_shadowmask.py), the two-room sample's unoccluded lamp and doorway
(tests/accuracy/test_two_rooms.py), the shadowed two rooms of the shader tests (through
tests/support/runtime_scenes.py) and SH probes baked at world points (through
tests/support/scenes.py).  Stage units are metres."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from usdlightvol.lights.sphere import SphereLight
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer
from usdlightvol.usd.author import cube, material, mesh, new_stage, place, quad, volume

ROOT = Path(__file__).resolve().parents[1]
_CACHE: dict[str, Path] = {}


def sample_maker(name: str):
    """samples/**/<name>.py (a bundled sample's maker, e.g. make_tworooms) loaded as a module."""
    if name not in _CACHE:
        (path,) = ROOT.joinpath("samples").rglob(f"{name}.py")
        spec = importlib.util.spec_from_file_location(name, path)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _CACHE[name] = mod
    return _CACHE[name]


def probe_sh(stage, points, samples=1024, seed=1, receiver="/probe", max_depth=None, **techniques):
    """Bake SH at world points directly (no files): (L0 (N,3), L1 (N,3,3), result);
    techniques: ProbeIntegrator's switches (mis, nee_alone, spherical_rect_min_solid_angle)."""
    scene = read_scene(stage)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    integ = ProbeIntegrator(scene, tracer, samples, seed, max_depth=max_depth, **techniques)
    res = integ.run(np.asarray(points, float) - scene.origin, receiver)
    return res.L0, res.L1, res


# -- ray offsets (tests/transport/test_offsets.py)
FAR = 5000.0


def lit_room(stage, room=True, far_triangle=True):
    """A RectLight 2 cm above a closed 2 m room's ceiling, shining down; a volume inside."""
    if room:
        cube(stage, "/Room", size=2.0, inward=True, mat=material(stage, "/M", (0.7,) * 3))
    if far_triangle:
        mesh(stage, "/Far", [(FAR, 0, 0), (FAR + 0.5, 0, 0), (FAR, 0.5, 0)], [[0, 1, 2]])
    light = place(UsdLux.RectLight.Define(stage, "/Light"), translate=(0, 1.02, 0), rotate=(-90, 0, 0))
    light.CreateWidthAttr(0.5)
    light.CreateHeightAttr(0.5)
    light.CreateIntensityAttr(100.0)
    volume(stage, "/Vol", size=(1.8, 1.8, 1.8), resolution=(3, 3, 3))


def leak_stage(room):
    st = new_stage()
    lit_room(st, room=room)
    return st


def lit_floor(offset):
    """A 10 m floor (albedo 0.5) under a distant light from above, `offset` from the origin of
    the bake frame (a tiny triangle on the far side keeps the frame's centre at the origin)."""
    st = new_stage()
    o = np.array(offset, float)
    quad(st, "/Floor", tuple(o), 5.0, normal_axis=1, up=True, mat=material(st, "/M", (0.5,) * 3))
    if np.any(o):
        mesh(st, "/Counter", [tuple(-o), tuple(-o + (0.01, 0, 0)), tuple(-o + (0, 0, 0.01))], [[0, 1, 2]])
    sun = UsdLux.DistantLight.Define(st, "/Sun")
    place(sun, rotate=(-90, 0, 0))
    sun.CreateIntensityAttr(1.0)
    sun.CreateAngleAttr(0.0)
    return st, o


# -- adaptive sampling (tests/transport/test_adaptive_sampling.py)
EMITTER = np.array([0.0, 0.3, 0.0])
HALF = 0.05  # a 10 cm emitter
RADIANCE = 100.0
CARD = np.array([0.0, -0.3, 0.0])
ALBEDO = 0.8


def rare_emitter_scene(half=HALF):
    st = new_stage()
    quad(
        st,
        "/Emitter",
        tuple(EMITTER),
        half,
        normal_axis=1,
        up=False,
        mat=material(st, "/E", (0, 0, 0), (RADIANCE,) * 3),
        double_sided=True,
    )
    volume(st, "/Vol", size=(2, 2, 2), resolution=(4, 4, 4))
    scene = read_scene(st)
    return scene, scene.volumes[0]


def emitter_l0(points, n=64, half=HALF):
    """Analytic L0 of the double-sided emitter: L * solid angle / 4 pi, by n x n quadrature."""
    g = (np.arange(n) + 0.5) / n * 2 * half - half
    x, z = np.meshgrid(g, g)
    q = np.stack([EMITTER[0] + x.ravel(), np.full(n * n, EMITTER[1]), EMITTER[2] + z.ravel()], axis=1)
    r = q[None] - points[:, None]
    d2 = (r**2).sum(-1)
    omega = (np.abs(r[..., 1]) / d2**1.5).sum(axis=1) * (2 * half / n) ** 2
    return RADIANCE * omega / (4 * np.pi)


def lit_card_scene():
    """A 10 cm diffuse card (facing up) lit by a DistantLight from above that is linked to the
    card only: the voxels get nothing but the card's reflection, found only by rays that hit
    it (no light sampling reaches it, whatever the emitter sampling)."""
    st = new_stage()
    quad(st, "/Card", tuple(CARD), HALF, normal_axis=1, up=True, mat=material(st, "/M", (ALBEDO,) * 3))
    sun = place(UsdLux.DistantLight.Define(st, "/Sun"), rotate=(-90, 0, 0))
    sun.CreateIntensityAttr(1.0)
    sun.CreateAngleAttr(0.0)
    coll = UsdLux.LightAPI(sun).GetLightLinkCollectionAPI()
    coll.CreateIncludeRootAttr(False)
    coll.CreateIncludesRel().AddTarget(Sdf.Path("/Card"))
    volume(st, "/Vol", size=(2, 2, 2), resolution=(4, 4, 4))
    scene = read_scene(st)
    return scene, scene.volumes[0]


def card_l0(points, n=64):
    """Analytic L0: the card's radiance albedo E / pi (E = 1) times its solid angle / 4 pi,
    for probes above it (64x64 quadrature)."""
    g = (np.arange(n) + 0.5) / n * 2 * HALF - HALF
    x, z = np.meshgrid(g, g)
    q = np.stack([CARD[0] + x.ravel(), np.full(n * n, CARD[1]), CARD[2] + z.ravel()], axis=1)
    r = q[None] - points[:, None]
    d2 = (r**2).sum(-1)
    omega = (np.maximum(-r[..., 1], 0.0) / d2**1.5).sum(axis=1) * (2 * HALF / n) ** 2
    return ALBEDO / np.pi * omega / (4 * np.pi)


# -- validity (tests/transport/test_validity.py)
def card_scene(path, double_sided):
    """A RectLight 2 cm under a 1 m single-sided card (its back faces the probes below), over a
    floor; the volume's top layer of voxels sits 12 cm under the card."""
    st = new_stage(str(path))
    m = material(st, "/M", (0.5,) * 3)
    quad(st, "/Floor", (0, 0, 0), 3.0, mat=m)
    quad(st, "/Card", (0, 0.95, 0), 0.5, up=True, mat=m, double_sided=double_sided)
    light = place(UsdLux.RectLight.Define(st, "/Light"), translate=(0, 0.93, 0), rotate=(-90, 0, 0))
    light.CreateWidthAttr(0.6)
    light.CreateHeightAttr(0.6)
    light.CreateIntensityAttr(20.0)
    volume(st, "/Vol", centre=(0, 0.5, 0), size=(2, 1, 2), resolution=(6, 3, 6))
    st.GetRootLayer().Save()
    return path


# -- shadow masks (tests/pipeline/test_shadowmask.py)
BIG = 50.0
CENTRE = np.array([0.0, 0.0, 3.0])
RADIUS = 0.5


def half_plane(z: float = 1.0) -> Tracer:
    """A large occluder in the plane z = z covering x > 0 (two triangles)."""
    v = np.array([[0, -BIG, z], [BIG, -BIG, z], [BIG, BIG, z], [0, BIG, z]], float)
    return Tracer(v, np.array([[0, 1, 2], [0, 2, 3]]))


def disk_occluder(radius: float, z: float, segments: int = 1024) -> Tracer:
    """A disk of the given radius in the plane z = z centred on the z axis (a fine fan, its
    vertices on a circle of radius r / cos(pi / n) so the polygon contains the disk; the
    difference in the blocked solid angle is below 1e-5 relative)."""
    r = radius / np.cos(np.pi / segments)
    a = 2 * np.pi * np.arange(segments) / segments
    v = np.vstack([[0.0, 0.0, z], np.stack([r * np.cos(a), r * np.sin(a), np.full(segments, z)], 1)])
    k = np.arange(segments)
    return Tracer(v, np.stack([np.zeros(segments, int), 1 + k, 1 + (k + 1) % segments], 1))


def sphere() -> SphereLight:
    return SphereLight("/L", np.ones(3), centre=CENTRE.copy(), radius=RADIUS)


def exact_half_plane(p: np.ndarray, n: int = 200_000) -> float:
    """Visible fraction of the sphere from p behind the half-plane z = 1, x > 0.

    A direction w is hidden iff its hit on z = 1 has x > 0, i.e. m . w > 0 with m = (1 - z_p,
    0, x_p): a great circle at angular distance beta (sin beta = unit(m) . axis) from the cone's
    axis.  On the ring at angle theta from the axis the visible share of the azimuth is
    (2 pi - 2 acos(k)) / 2 pi, k = -tan(beta) / tan(theta) clipped to [-1, 1]; integrated over
    theta by the midpoint rule (a smooth 1D integrand: no Embree, no sampling)."""
    axis = (CENTRE - p) / np.linalg.norm(CENTRE - p)
    t = np.arcsin(RADIUS / np.linalg.norm(CENTRE - p))
    m = np.array([1.0 - p[2], 0.0, p[0]])
    sin_b = float(m @ axis / np.linalg.norm(m))
    tan_b = sin_b / np.sqrt(1 - sin_b**2)
    theta = (np.arange(n) + 0.5) / n * t
    k = np.clip(-tan_b / np.tan(theta), -1.0, 1.0)
    visible = np.sum(np.sin(theta) * (2 * np.pi - 2 * np.arccos(k))) * (t / n)
    return float(visible / (2 * np.pi * (1 - np.cos(t))))


# -- the two-room sample (tests/accuracy/test_two_rooms.py)
tworooms = sample_maker("make_tworooms")
L = tworooms.LAMP_INTENSITY * np.array(tworooms.LAMP_COLOR)
C = np.array(tworooms.LAMP)
S = tworooms.LAMP_RADIUS
R = S * np.sqrt(L.max() / tworooms.LAMP_CUTOFF)  # the cutoff's range: 8 m


def unoccluded(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(L0 (N, 3), L1 (N, 3, 3)) of the unshadowed sphere light: L0 = L s^2 / (2 d^2) times the
    window smoothstep(saturate((1 - d^2 / R^2) 4/3)), L1 = L0 toward the light."""
    d = C - p
    d2 = np.einsum("ij,ij->i", d, d)
    t = np.clip((1 - d2 / R**2) * 4 / 3, 0, 1)
    a0 = 0.5 * S * S / d2 * t * t * (3 - 2 * t)
    l0 = a0[:, None] * L
    return l0, l0[:, :, None] * (d / np.sqrt(d2)[:, None])[:, None, :]


def doorway_margin(p: np.ndarray) -> np.ndarray:
    """(N,) signed clearance of the lamp's cone from p through the doorway, over both faces of
    the partition wall: > 0 when every line from p to the lamp sphere passes through the
    opening with that much room, < 0 when every line misses it by that much (the
    cone's cross-section is taken 1.5x its radius, plus 5 cm)."""
    out = np.full(len(p), np.inf)
    miss = np.full(len(p), np.inf)
    for xf in (-tworooms.WALL, tworooms.WALL):
        f = (xf - C[0]) / (p[:, 0] - C[0])
        q = C + (p - C) * f[:, None]  # where the centre line crosses the face
        cone = 1.5 * S * (p[:, 0] - xf) / (p[:, 0] - C[0]) + 0.05
        y, z = q[:, 1], q[:, 2]
        inside = np.minimum.reduce([y - 0.0, tworooms.DOOR_TOP - y, z - tworooms.DOOR_Z[0], tworooms.DOOR_Z[1] - z])
        dy = np.maximum(np.maximum(0.0 - y, y - tworooms.DOOR_TOP), 0.0)
        dz = np.maximum(np.maximum(tworooms.DOOR_Z[0] - z, z - tworooms.DOOR_Z[1]), 0.0)
        outside = np.hypot(dy, dz)
        out = np.minimum(out, inside - cone)  # clear inside the opening
        miss = np.minimum(miss, outside - cone)  # clear outside it
    return np.where(out > 0, out, np.where(miss > 0, -miss, 0.0))


def voxel_centres(vol_prim, res):
    world = np.linalg.inv(np.array(vol_prim.GetAttribute("lightVolume:worldToLocal").Get(), float).reshape(4, 4))
    k, j, i = np.meshgrid(*(np.arange(n) for n in res[::-1]), indexing="ij")
    local = (np.stack([i.ravel(), j.ravel(), k.ravel()], 1) + 0.5) / np.array(res) - 0.5
    return local @ world[:3, :3] + world[3, :3]


def baked_shadowed_rooms(folder: Path) -> Path:
    """samples/tworooms (lamp with baked shadows in room A, baked panel in room B) plus a
    higher-weight regular volume over the doorway (its masks blend with the room volume's over
    its 0.5 m edge) and an additive volume in room B (its mask is not used), baked at 8 samples
    into folder/lit.usda; cached per folder."""
    key = f"{folder}:shadowed"
    if key not in _CACHE:
        make_samples = sample_maker("make_samples")
        src = folder / "tworooms.usda"
        tworooms.make(src, fill=True)
        stage = Usd.Stage.Open(str(src))
        for name, centre, size, extra in (
            (
                "Doorway",
                (0.0, 1.2, 1.1),
                (2.0, 2.4, 2.0),
                {
                    "lightVolume:weight": (Sdf.ValueTypeNames.Float, 1.0),
                    "lightVolume:smoothBlending": (Sdf.ValueTypeNames.Float, 0.5),
                },
            ),
            ("Glow", (2.5, 1.0, -1.0), (2.0, 2.0, 2.0), {"lightVolume:additive": (Sdf.ValueTypeNames.Bool, True)}),
        ):
            vol = UsdGeom.Xform.Define(stage, f"/TwoRooms/{name}")
            api = UsdGeom.XformCommonAPI(vol)
            api.SetTranslate(Gf.Vec3d(*centre))
            api.SetScale(Gf.Vec3f(*size))
            make_samples._apply_volume(vol.GetPrim())
            for attr, (kind, value) in extra.items():
                vol.GetPrim().CreateAttribute(attr, kind).Set(value)
        stage.GetRootLayer().Save()
        out = folder / "lit.usda"
        usdlightvol.bake(str(src), output=str(out), samples=8, shadow_samples=64, probes=False)
        _CACHE[key] = out
    return _CACHE[key]
