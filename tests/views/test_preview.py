"""Cameras, primary rays, the path-traced reference, preview renders, PNGs and slices."""

import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, quad, volume
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer
from usdlightvol.views import preview, render, slices

SAMPLES = Path(__file__).resolve().parents[2] / "samples"
SIZE = (64, 48)
# Measured on the Cornell sample baked at 64 samples, 64x48 pixels, 64 paths per pixel, seeds 0:
# relative RMS 0.440 (the reference's own noise 0.132; without it 0.420).  Bound with margin:
RMS_BOUND = 0.55


@pytest.fixture(scope="module")
def cornell(tmp_path_factory):
    d = tmp_path_factory.mktemp("cornell")
    src = d / "cornell.usda"
    shutil.copy(SAMPLES / "cornell" / "cornell.usda", src)
    out = d / "lit.usda"
    usdlightvol.bake(str(src), output=str(out), samples=64)
    return out


@pytest.fixture(scope="module")
def shot(cornell):
    return preview.render_preview(str(cornell), size=SIZE, reference=True, reference_samples=64)


@pytest.fixture(scope="module")
def cornell_scene(cornell):
    scene = read_scene(Usd.Stage.Open(str(cornell)))
    return scene, Tracer(scene.vertices, scene.triangles)


# -- cameras -----------------------------------------------------------------------------------


def _camera_stage(aperture=(24.0, 18.0), offset=(0.0, 0.0), ortho=False):
    st = new_stage()
    cam = UsdGeom.Camera.Define(st, "/Cam")
    api = UsdGeom.XformCommonAPI(cam)
    api.SetTranslate(Gf.Vec3d(1.0, 2.0, 10.0))
    api.SetRotate(Gf.Vec3f(-10.0, 20.0, 5.0))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(aperture[0])
    cam.CreateVerticalApertureAttr(aperture[1])
    cam.CreateHorizontalApertureOffsetAttr(offset[0])
    cam.CreateVerticalApertureOffsetAttr(offset[1])
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500.0))
    if ortho:
        cam.CreateProjectionAttr(UsdGeom.Tokens.orthographic)
    return st


@pytest.mark.parametrize("ortho", [False, True])
def test_camera_from_prim_matches_gf_frustum(ortho):
    st = _camera_stage(offset=(2.0, -1.0), ortho=ortho)
    cam = render.camera_from_prim(st, "/Cam", SIZE)
    frustum = UsdGeom.Camera(st.GetPrimAtPath("/Cam")).GetCamera(Usd.TimeCode.Default()).frustum
    m = frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix()
    rng = np.random.default_rng(0)
    pts = cam.position + 20 * cam.forward + rng.normal(size=(20, 3)) * 2.0
    ndc = np.array([m.Transform(Gf.Vec3d(*p)) for p in pts])
    expect = np.column_stack([(ndc[:, 0] + 1) / 2 * SIZE[0], (1 - ndc[:, 1]) / 2 * SIZE[1]])
    px, depth = cam.project(pts)
    assert np.allclose(px, expect, atol=1e-6)
    assert np.all(depth > 0)
    # a ray through a point's pixel position passes through the point
    o, d, _ = cam.rays(px)
    off = (pts - o) - np.einsum("ij,ij->i", pts - o, d)[:, None] * d
    assert np.abs(off).max() < 1e-8 * 20
    assert cam.near == pytest.approx(0.5) and cam.far == pytest.approx(500.0)


def test_camera_window_fits_other_aspects_and_round_trips():
    st = _camera_stage(aperture=(36.0, 12.0))  # 3:1 into a 4:3 image
    cam = render.camera_from_prim(st, "/Cam", SIZE)
    left, right, bottom, top = cam.window
    assert (right - left) / (top - bottom) == pytest.approx(SIZE[0] / SIZE[1])
    assert (right - left) == pytest.approx(36.0 / 35.0)  # horizontal kept, vertical enlarged
    again = render.camera_from_gf(cam.to_gf(), SIZE)
    assert np.allclose(again.window, cam.window) and np.allclose(again.to_world, cam.to_world)


def test_camera_prim_errors_name_the_prim():
    st = _camera_stage()
    with pytest.raises(usdlightvol.BakeError, match="/Nope"):
        render.camera_from_prim(st, "/Nope", SIZE)
    UsdGeom.Xform.Define(st, "/X")
    with pytest.raises(usdlightvol.BakeError, match="/X: not a UsdGeom.Camera"):
        render.camera_from_prim(st, "/X", SIZE)


def test_auto_camera_goes_inside_a_closed_room():
    st = new_stage()
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.6, 0.6, 0.6)))
    cube(st, "/Block", centre=(0.8, -1.5, 0.3), size=1.0)
    volume(st, "/Vol", size=(3.8, 3.8, 3.8), resolution=(4, 4, 4))
    cam = render.auto_camera(st, SIZE)
    assert np.all(np.abs(cam.position) < 1.9)
    scene = read_scene(st)
    hits = render.primary_hits(scene, Tracer(scene.vertices, scene.triangles), cam)
    assert hits.mask.all() and not hits.through_culled.any()


def test_auto_camera_shoots_the_cornell_box_through_its_open_front(cornell_scene):
    scene, tracer = cornell_scene
    cam = render.auto_camera(scene, SIZE, tracer)
    assert cam.forward @ np.array([0.0, 0.0, -1.0]) > 0.99 and cam.position[2] > 555
    hits = render.primary_hits(scene, tracer, cam)
    assert hits.mask.mean() > 0.95 and not hits.through_culled.any()
    names = {scene.prim_paths[scene.prim_of[t]].rsplit("/", 1)[-1] for t in hits.triangles[hits.mask]}
    assert {"Floor", "Ceiling", "Back", "Left", "Right", "ShortBlock", "TallBlock"} <= names
    assert hits.light_mask.any()  # the ceiling light is in view


# -- the path-traced reference ---------------------------------------------------------------


def test_reference_under_a_dome_is_exact():
    st = new_stage()
    quad(st, "/Floor", (0, 0, 0), 5.0, normal_axis=1, up=True, mat=material(st, "/M", (0.5, 0.25, 0.1)))
    UsdLux.DomeLight.Define(st, "/Sky").CreateIntensityAttr(2.0)
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles)
    pts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -2.0]])
    up = np.tile([0.0, 1.0, 0.0], (2, 1))
    e = render.path_traced_irradiance(scene, tracer, pts, up, samples=16)
    assert np.allclose(e, 2.0, rtol=1e-9)  # every path escapes to the sky
    rad = render.path_traced_radiance(scene, tracer, pts, up, samples=16, triangles=np.zeros(2, int))
    assert np.allclose(rad, 2.0 * np.array([0.5, 0.25, 0.1]), rtol=1e-9)


def test_reference_agrees_with_the_bake_integrator(cornell_scene):
    """At a point in mid-air, E(n)/pi over many normals n projects to the integrator's L1 SH:
    mean_n E/pi = L0 and 3 mean_n n E/pi = L1 (the L1 least-squares fit over the sphere)."""
    scene, tracer = cornell_scene
    p = np.array([[150.0, 300.0, 400.0]])
    k = 512
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5**0.5) * i
    n = np.column_stack([r * np.cos(phi), r * np.sin(phi), z])
    e = render.path_traced_irradiance(scene, tracer, np.repeat(p, k, axis=0), n, samples=32, seed=3)
    L0, L1 = e.mean(axis=0), 3 * np.einsum("kc,kj->cj", e, n) / k
    res = ProbeIntegrator(scene, tracer, 4096, seed=1).run(p - scene.origin, "/Cornell/LightVolume")
    assert np.allclose(L0, res.L0[0], rtol=0.03)
    assert np.abs(L1 - res.L1[0]).max() < 0.06 * np.abs(res.L1[0]).max()


# -- the preview -----------------------------------------------------------------------------


def _pixels(shot, cornell_scene, world_points, prim_name):
    """Flat pixel indices of world points, checking the camera sees them on the named prim."""
    scene, tracer = cornell_scene
    cam = shot["camera"]
    idx = cam.pixel_index(np.asarray(world_points, float))
    assert np.all(idx >= 0)
    hits = render.primary_hits(scene, tracer, cam)
    assert hits.mask[idx].all()
    names = [scene.prim_paths[scene.prim_of[t]].rsplit("/", 1)[-1] for t in hits.triangles[idx]]
    assert names == [prim_name] * len(idx)
    assert np.linalg.norm(hits.points[idx] - world_points, axis=1).max() < 25.0  # within a pixel
    return idx, hits


def _light_visible(scene, tracer, points):
    """(N,) fraction of a 6x6 grid of points on the ceiling light visible from world points."""
    light = scene.sampled_lights[0]
    g = np.linspace(0.0, 1.0, 6)
    q, _ = light.points(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2))
    o = np.repeat(points - scene.origin + [0.0, 0.01, 0.0], len(q), axis=0)
    d = np.tile(q, (len(points), 1)) - o
    dist = np.linalg.norm(d, axis=1)
    blocked = tracer.occluded(o, d / dist[:, None], dist - 1e-3)
    return 1.0 - blocked.reshape(len(points), -1).mean(axis=1)


def test_preview_is_finite_and_shaped(shot):
    assert shot["image"].shape == (SIZE[1], SIZE[0], 3) and shot["reference"].shape == shot["image"].shape
    assert np.all(np.isfinite(shot["image"])) and np.all(np.isfinite(shot["reference"]))
    assert shot["mask"].mean() > 0.9 and shot["in_volume"][shot["mask"]].all()


def test_floor_in_the_light_is_brighter_than_in_the_tall_blocks_shadow(shot, cornell_scene):
    scene, tracer = cornell_scene
    lit = np.array([[140.0, 0.0, 340.0], [120.0, 0.0, 360.0]])  # in front of the short block
    dark = np.array([[500.0, 0.0, 350.0], [515.0, 0.0, 340.0]])  # between tall block and red wall
    (il, hits), (idark, _) = _pixels(shot, cornell_scene, lit, "Floor"), _pixels(shot, cornell_scene, dark, "Floor")
    assert np.all(_light_visible(scene, tracer, hits.points[il]) == 1.0)  # fully lit
    assert np.all(_light_visible(scene, tracer, hits.points[idark]) == 0.0)  # umbra
    y = shot["image"].reshape(-1, 3) @ preview.LUMA
    ref = shot["reference"].reshape(-1, 3) @ preview.LUMA
    assert ref[il].min() > 3 * ref[idark].max()  # measured 5.4; the reference agrees
    assert y[il].min() > 2.5 * y[idark].max()  # measured 5.1


def test_colour_bleeds_from_the_red_and_green_walls(shot, cornell_scene):
    near_red = np.array([[525.0, 450.0, 0.0], [525.0, 400.0, 0.0]])  # back wall by the red wall (x=555)
    near_green = np.array([[30.0, 450.0, 0.0], [30.0, 400.0, 0.0]])  # by the green wall (x=0)
    ir, _ = _pixels(shot, cornell_scene, near_red, "Back")
    ig, _ = _pixels(shot, cornell_scene, near_green, "Back")
    img = shot["image"].reshape(-1, 3)
    r_over_g = img[:, 0] / img[:, 1]
    assert r_over_g[ir].min() > 1.3 * r_over_g[ig].max()  # measured 2.08 vs 1.31 (the light is orange)
    ref = shot["reference"].reshape(-1, 3)
    assert (ref[ir, 0] / ref[ir, 1]).mean() > (ref[ig, 0] / ref[ig, 1]).mean()


def test_preview_matches_the_path_traced_reference(shot):
    print(f"relative RMS {shot['rms']:.3f}, reference noise {shot['reference_noise']:.3f}")
    assert shot["rms"] < RMS_BOUND
    assert shot["reference_noise"] < shot["rms"]
    light = ~shot["mask"] & (shot["image"].max(axis=2) > 1.0)  # the light shows in both
    assert light.any() and np.allclose(shot["image"][light], shot["reference"][light])


def test_preview_with_a_camera_prim(cornell, tmp_path):
    st = Usd.Stage.Open(str(cornell))
    cam = UsdGeom.Camera.Define(st, "/Cam")
    UsdGeom.XformCommonAPI(cam).SetTranslate(Gf.Vec3d(277.5, 277.5, 1300.0))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 10000.0))
    r = preview.render_preview(st, camera="/Cam", size=(32, 24))
    assert r["camera"].path == "/Cam" and r["image"].shape == (24, 32, 3)
    assert r["mask"].mean() > 0.5
    with pytest.raises(usdlightvol.BakeError, match="no baked light volumes"):
        preview.render_preview(str(SAMPLES / "cornell" / "cornell.usda"))


# -- PNG output --------------------------------------------------------------------------------


def _png_size(path):
    inp = oiio.ImageInput.open(str(path))
    try:
        s = inp.spec()
        return s.width, s.height, s.nchannels
    finally:
        inp.close()


def test_pngs_and_side_by_side(shot, tmp_path):
    ev = preview.write_png(tmp_path / "a.png", shot["image"], mask=shot["mask"])
    assert np.isfinite(ev) and _png_size(tmp_path / "a.png") == (SIZE[0], SIZE[1], 3)
    preview.side_by_side(tmp_path / "b.png", shot["image"], shot["reference"], shot["mask"])
    assert _png_size(tmp_path / "b.png") == (3 * SIZE[0] + 4, SIZE[1], 3)
    t = preview.tonemap(np.array([[0.0, 0.18, 1e9]]), 0.0)
    assert t[0, 0] == 0.0 and 0.4 < t[0, 1] < 0.7 and t[0, 2] == pytest.approx(1.0)


def test_slices(cornell, tmp_path):
    paths = slices.write_slices(str(cornell), "/Cornell/LightVolume", tmp_path, axis="y", count=4, pixels_per_voxel=2)
    assert [Path(p).name for p in paths] == [f"Cornell_LightVolume.{q}.png" for q in ("L0", "L1dir", "validity")]
    w, h, c = _png_size(paths[0])
    assert (w, h) == (2 * (2 * 17) + 3 * slices.GAP, 2 * (2 * 17) + 3 * slices.GAP) and c == 3
    paths = slices.write_slices(str(cornell), "/Cornell/LightVolume", tmp_path / "pre", axis="x")
    assert all(Path(p).exists() and Path(p).name.startswith("pre.") for p in paths)
    with pytest.raises(usdlightvol.BakeError, match="not baked"):
        slices.write_slices(str(SAMPLES / "cornell" / "cornell.usda"), "/Cornell/LightVolume", tmp_path)


def _box_distance(p, lo, hi):
    """Euclidean distance from p to the solid box [lo, hi] (0 inside), and whether p is inside."""
    q = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return float(np.linalg.norm(q)), bool(np.all((p > lo) & (p < hi)))


def test_auto_camera_never_starts_inside_or_against_geometry():
    """A closed room cluttered with boxes at the places the inside views start from (beside
    each wall, level and high up): the chosen eye is outside every box and clear of every
    surface by the documented margin (distances computed analytically here)."""
    st = new_stage()
    half = 2.0
    cube(st, "/Room", size=2 * half, inward=True, mat=material(st, "/M", (0.6, 0.6, 0.6)))
    boxes = []
    for axis in (0, 2):
        for sgn in (1, -1):
            for height in (0.0, 0.9 * half):
                c = np.zeros(3)
                c[axis] = sgn * 0.9 * half
                c[1] = height
                cube(st, f"/Clutter_{axis}_{'p' if sgn > 0 else 'n'}_{int(height * 10)}", centre=tuple(c), size=0.6)
                boxes.append((c - 0.3, c + 0.3))
    volume(st, "/Vol", size=(3.8, 3.8, 3.8), resolution=(4, 4, 4))
    cam = render.auto_camera(st, SIZE)
    eye = cam.position
    margin = render.CLEARANCE * np.linalg.norm([3.8, 3.8, 3.8])
    for lo, hi in boxes:
        dist, inside = _box_distance(eye, lo, hi)
        assert not inside and dist >= margin * 0.999
    assert np.all(np.abs(eye) <= half - margin * 0.999)  # inside the room, off its walls
    scene = read_scene(st)
    hits = render.primary_hits(scene, Tracer(scene.vertices, scene.triangles), cam)
    assert hits.mask.all() and not hits.through_culled.any()
    assert np.unique(scene.prim_of[hits.triangles[hits.mask]]).size >= 2  # not a single surface


def test_auto_camera_shows_a_closed_object_that_fills_its_volume_from_outside():
    """A closed teapot-like object on a floor (a round body, a thin spout and handle reaching
    out to the sides), the volume drawn tight around it: from inside the volume's box the views
    are close-ups of the body (each covers the frame, with one surface); the chosen view is from
    outside the body and shows its outline against the background."""
    st = new_stage()
    quad(st, "/Floor", (0.0, -1.0, 0.0), 8.0, normal_axis=1, up=True, mat=material(st, "/M", (0.5, 0.5, 0.5)))
    UsdGeom.Sphere.Define(st, "/Pot/Body").CreateRadiusAttr(1.0)
    for name, x in (("Spout", 1.5), ("Handle", -1.5)):
        arm = UsdGeom.Cylinder.Define(st, f"/Pot/{name}")
        arm.CreateRadiusAttr(0.08)
        arm.CreateHeightAttr(1.2)
        arm.CreateAxisAttr("X")
        UsdGeom.XformCommonAPI(arm).SetTranslate(Gf.Vec3d(x, 0.0, 0.0))
    volume(st, "/Vol", centre=(0.0, 0.0, 0.0), size=(4.3, 2.05, 2.05), resolution=(4, 4, 4))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles)
    cam = render.auto_camera(scene, SIZE, tracer)
    hits = render.primary_hits(scene, tracer, cam, show_lights=False)
    body = np.zeros(hits.mask.shape, bool)
    body[hits.mask] = [scene.prim_paths[scene.prim_of[t]] == "/Pot/Body" for t in hits.triangles[hits.mask]]
    img = body.reshape(SIZE[1], SIZE[0])
    assert 0.1 < img.mean() < 0.9  # the body in frame, not filling it
    assert not (img[0].any() and img[-1].any() and img[:, 0].any() and img[:, -1].any())  # not cropped all round


def test_auto_camera_shows_more_than_one_face_of_a_box_that_fills_its_volume():
    """A closed crate filling its volume: from outside a side, its face fills the frame (a
    single-colour picture, what the score took before it counted the cells a view sees); the
    chosen view is outside the crate and sees at least three of its faces."""
    st = new_stage()
    quad(st, "/Floor", (0.0, -1.0, 0.0), 8.0, normal_axis=1, up=True, mat=material(st, "/M", (0.5, 0.5, 0.5)))
    cube(st, "/Crate", centre=(0.0, 0.0, 0.0), size=2.0)
    volume(st, "/Vol", centre=(0.0, 0.0, 0.0), size=(2.04, 2.04, 2.04), resolution=(4, 4, 4))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles)
    cam = render.auto_camera(scene, SIZE, tracer)
    assert np.max(np.abs(cam.position)) > 1.0  # outside the crate
    hits = render.primary_hits(scene, tracer, cam, show_lights=False)
    crate = hits.mask.copy()
    crate[hits.mask] = [scene.prim_paths[scene.prim_of[t]] == "/Crate" for t in hits.triangles[hits.mask]]
    normals = np.round(hits.normals[crate]).astype(int)
    faces = {tuple(n) for n in normals[np.abs(normals).sum(axis=1) == 1]}
    assert len(faces) >= 3


def test_reference_irradiance_under_an_emissive_quad_and_a_sphere():
    """The reference renderer through ProbeIntegrator.gather (MIS against cosine sampling):
    E/pi at an upward point under an emissive quad and a SphereLight, against quadrature."""
    st = new_stage()
    quad(st, "/Glow", (0.3, 1.0, 0), 0.4, normal_axis=1, up=False, mat=material(st, "/E", (0, 0, 0), (5.0,) * 3))
    ball = UsdLux.SphereLight.Define(st, "/Ball")
    ball.CreateRadiusAttr(0.2)
    ball.CreateIntensityAttr(3.0)
    UsdGeom.XformCommonAPI(ball).SetTranslate(Gf.Vec3d(-1.0, 1.0, 0.0))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles)
    e = render.path_traced_irradiance(scene, tracer, np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), samples=8192)
    k = 400
    s = (np.arange(k) + 0.5) / k * 0.8 - 0.4
    X, Z = np.meshgrid(s + 0.3, s)
    q = np.stack([X.ravel(), np.ones(X.size), Z.ravel()], 1)
    r = np.linalg.norm(q, axis=1)
    cos = q[:, 1] / r
    quad_e = 5.0 * (cos * cos * (0.8 / k) ** 2 / r**2).sum() / np.pi  # cos at receiver x cos at the quad
    d = np.sqrt(2.0)
    sphere_e = 3.0 * (0.2 / d) ** 2 * (1.0 / d)  # L sin^2 t cos(45 deg), fully above
    assert e[0, 0] == pytest.approx(quad_e + sphere_e, rel=0.01)
