"""Opacity: opacityThreshold cut-outs (alpha from a texture's `a` output) and stochastic
transmission, for shadow rays, paths, the validity pre-pass and the preview's primary rays."""

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdLux, UsdShade

from tests.support.scenes import cube, new_stage, place, probe_sh, quad, textured_material, uv_quad, write_image
from tests.support.stats import se_of_mean, within_sigmas
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer
from usdlightvol.views import render

E = 1.5  # the sun's irradiance (straight down)
N = 8  # checker texels per side


def _sun(st):
    sun = place(UsdLux.DistantLight.Define(st, "/Sun"), rotate=(-90, 0, 0))
    sun.CreateIntensityAttr(E), sun.CreateAngleAttr(0.0)


def _opacity_material(st, path, opacity, threshold=None):
    mat = UsdShade.Material.Define(st, path)
    sh = UsdShade.Shader.Define(st, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0, 0, 0))
    if opacity is not None:
        sh.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
    if threshold is not None:
        sh.CreateInput("opacityThreshold", Sdf.ValueTypeNames.Float).Set(threshold)
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    return mat


CARD = [(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)]  # y = 1 over x, z in [0, 1], st = (x, z)
CARD_ST = [(0, 0), (0, 1), (1, 1), (1, 0)]


def _checker_card(tmp_path):
    """A black card whose alpha is an N x N checker (texel (row, col) alpha (row + col) % 2,
    row 0 the top), cut where opacity < 0.5."""
    rgba = np.zeros((N, N, 4), np.float32)
    rgba[..., 3] = (np.add.outer(np.arange(N), np.arange(N)) % 2).astype(np.float32)
    write_image(tmp_path / "checker.exr", rgba)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(
        st, "/M", "./checker.exr", wrap=("repeat", "repeat"), threshold=0.5, alpha_to_opacity=True, diffuse=(0, 0, 0)
    )
    uv_quad(st, "/Card", CARD, CARD_ST, mat)
    _sun(st)
    return st


def _probe_grid(k=16, y=0.5):
    g = (np.arange(k) + 0.5) / k  # never on a texel boundary of the checker
    x, z = np.meshgrid(g, g)
    return np.stack([x.ravel(), np.full(x.size, y), z.ravel()], axis=1)


def test_checker_cutout_lets_the_sun_through_its_open_texels(tmp_path):
    """Bilinear alpha below 0.5 is exactly where the nearest texel has alpha 0 (for a checker),
    so the probe straight under st (u, v) sees the sun iff texel (floor((1 - v) N), floor(u N))
    is open: L0 = E / 4 pi there and 0 elsewhere (black card, nothing else in the scene)."""
    st = _checker_card(tmp_path)
    pts = _probe_grid()
    L0, _, _ = probe_sh(st, pts, samples=64, seed=1)
    col, row = np.floor(pts[:, 0] * N).astype(int), np.floor((1 - pts[:, 2]) * N).astype(int)
    open_ = (row + col) % 2 == 0
    assert open_.mean() == 0.5
    assert np.allclose(L0[:, 0], np.where(open_, E / (4 * np.pi), 0.0), atol=1e-12)


def test_an_opaque_card_blocks_the_sun(tmp_path):
    st = new_stage()
    quad(st, "/Card", (0.5, 1.0, 0.5), 0.5, mat=_opacity_material(st, "/M", None))
    _sun(st)
    L0, _, _ = probe_sh(st, _probe_grid(4), samples=64)
    assert np.all(L0 == 0.0)


def test_constant_opacity_below_the_threshold_cuts_everything(tmp_path):
    st = new_stage()
    quad(st, "/Card", (0.5, 1.0, 0.5), 0.5, mat=_opacity_material(st, "/M", 0.3, threshold=0.5))
    _sun(st)
    L0, _, _ = probe_sh(st, _probe_grid(4), samples=64)
    assert np.allclose(L0, E / (4 * np.pi), rtol=1e-12)


def test_stochastic_transmission_passes_one_minus_opacity_of_the_sun():
    st = new_stage()
    quad(st, "/Card", (0.5, 1.0, 0.5), 0.5, mat=_opacity_material(st, "/M", 0.25))
    _sun(st)
    L0, _, res = probe_sh(st, _probe_grid(4), samples=1024, seed=2)
    want = 0.75 * E / (4 * np.pi)
    mean, se = L0[:, 0].mean(), se_of_mean(res.se_L0[:, 0])
    assert se > 0 and abs(mean - want) < 4 * se, (mean, want, se)
    assert within_sigmas(L0[:, 0], want, res.se_L0[:, 0], 5)


def test_closest_hits_pass_transparent_layers_with_probability_one_minus_opacity():
    """Rays up through two stacked cards of opacity 0.25 and 0.5 to an opaque ceiling:
    each layer stops a ray with its opacity, so 0.25, 0.75 x 0.5 and 0.375 reach each surface;
    the distances are those of the surfaces each ray stops on."""
    st = new_stage()
    quad(st, "/A", (0, 1, 0), 1.0, mat=_opacity_material(st, "/MA", 0.25), up=False)
    quad(st, "/B", (0, 2, 0), 1.0, mat=_opacity_material(st, "/MB", 0.5), up=False)
    quad(st, "/C", (0, 3, 0), 1.0, up=False)
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    rng = np.random.default_rng(0)
    n = 40000
    o = np.stack([rng.uniform(-0.9, 0.9, n), np.zeros(n), rng.uniform(-0.9, 0.9, n)], axis=1) - scene.origin
    d = np.tile([0.0, 1.0, 0.0], (n, 1))
    h = tracer.closest(o, d)
    assert h.hit.all()
    which = np.array(scene.prim_paths)[scene.prim_of[h.prim]]
    for name, p, t in (("/A", 0.25, 1.0), ("/B", 0.75 * 0.5, 2.0), ("/C", 0.75 * 0.5, 3.0)):
        frac = np.mean(which == name)
        assert abs(frac - p) < 4 * np.sqrt(p * (1 - p) / n), (name, frac, p)
        assert np.allclose(h.t[which == name], t, rtol=1e-9)
    again = tracer.closest(o, d)  # deterministic: a hash of each ray
    assert np.array_equal(again.prim, h.prim)
    blocked = tracer.occluded(o, d, np.full(n, 2.5))  # shadow rays to y = 2.5: A or B stops them
    assert abs(blocked.mean() - (1 - 0.75 * 0.5)) < 4 * np.sqrt(0.375 * 0.625 / n)


def test_a_probe_inside_a_fully_cut_closed_box_stays_valid_and_lit():
    """A closed single-sided box around a probe: opaque, every pre-pass ray meets a back face
    (inside: invalid and not baked); fully cut (opacity 0.1 under threshold 0.5), the rays
    leave it: valid, and the dome of radiance 1 lights it fully (L0 = 1, L1 = 0)."""
    for opacity, inside in ((None, True), (0.1, False)):
        st = new_stage()
        cube(st, "/Box", (0, 0, 0), 1.0, mat=_opacity_material(st, "/M", opacity, threshold=0.5))
        UsdLux.DomeLight.Define(st, "/Sky").CreateIntensityAttr(1.0)
        scene = read_scene(st)
        integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles, scene.surface), 64, seed=0)
        frac = integ.backface_fraction(np.zeros((1, 3)) - scene.origin)
        if inside:
            assert frac[0] == 1.0
            continue
        assert frac[0] == 0.0
        res = integ.run(np.zeros((1, 3)) - scene.origin, "/probe")
        st2 = new_stage()  # the same sky without the box
        UsdLux.DomeLight.Define(st2, "/Sky").CreateIntensityAttr(1.0)
        s2 = read_scene(st2)
        ref = ProbeIntegrator(s2, Tracer(s2.vertices, s2.triangles), 64, seed=0).run(
            np.zeros((1, 3)) - s2.origin, "/probe"
        )
        assert np.allclose(res.L0, 1.0, rtol=1e-9)
        assert np.allclose(res.L1, ref.L1, atol=1e-9)


def test_preview_primary_rays_see_through_cut_texels(tmp_path):
    st = _checker_card(tmp_path)
    quad(st, "/Floor", (0.5, 0.0, 0.5), 0.5, mat=_opacity_material(st, "/MF", None))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles, scene.surface)
    cam = render.look_at(
        np.array([0.5, 3.0, 0.5]), np.array([0.5, 0.0, 0.5]), np.array([0.0, 0.0, -1.0]), 20.0, (32, 32)
    )
    hits = render.primary_hits(scene, tracer, cam)
    names = np.array(scene.prim_paths)[scene.prim_of[np.maximum(hits.triangles, 0)]]
    on_card = hits.mask & (np.abs(hits.points[:, 0] - 0.5) < 0.5) & (np.abs(hits.points[:, 2] - 0.5) < 0.5)
    floor = names == "/Floor"
    assert floor[hits.mask].any() and (names[hits.mask] == "/Card").any()
    # a pixel reaches the floor iff the card is open where its ray crosses y = 1
    x = hits.points + (1.0 - hits.points[:, 1:2]) / hits.directions[:, 1:2] * hits.directions
    col, row = np.floor(x[:, 0] * N).astype(int), np.floor((1 - x[:, 2]) * N).astype(int)
    inside = (x[:, 0] > 0) & (x[:, 0] < 1) & (x[:, 2] > 0) & (x[:, 2] < 1)
    frac = x[:, [0, 2]] * N
    clear = np.all(np.abs(frac - np.round(frac)) > 0.02, axis=1)  # away from texel edges
    sel = hits.mask & inside & clear & on_card
    assert sel.sum() > 100
    assert np.array_equal(floor[sel], ((row + col) % 2 == 0)[sel])


def test_scenes_without_clear_materials_trace_as_before():
    st = new_stage()
    quad(st, "/Card", (0, 1, 0), 1.0, mat=_opacity_material(st, "/M", None))
    scene = read_scene(st)
    assert scene.surface is None
    assert Tracer(scene.vertices, scene.triangles, scene.surface).surface is None


@pytest.mark.parametrize("opacity", [1.0, 0.6])
def test_threshold_at_or_under_the_opacity_is_opaque(opacity):
    st = new_stage()
    quad(st, "/Card", (0.5, 1.0, 0.5), 0.5, mat=_opacity_material(st, "/M", opacity, threshold=0.5))
    _sun(st)
    L0, _, _ = probe_sh(st, _probe_grid(2), samples=16)
    assert np.all(L0 == 0.0)
