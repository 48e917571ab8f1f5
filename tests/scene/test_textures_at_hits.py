"""Textures evaluated at hit points: texel lookups (UsdTransform2d, wrap modes, indexed and
faceVarying st, sRGB / raw, UDIM tiles) against hand-computed texels, and a half-red,
half-green floor whose halves light the probes above them in their own colour, against the
analytic solid angles of the halves."""

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from tests.support.scenes import new_stage, place, probe_sh, textured_material, uv_quad, write_image
from tests.support.stats import within_sigmas
from usdlightvol.scene.scene import read_scene

# a floor quad on y = 0 over x, z in [0, 1], st = (x, z) at its corners, facing up
FLOOR = [(0, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, 0)]
FLOOR_ST = [(0, 0), (0, 1), (1, 1), (1, 0)]


def albedo_at_st(scene, uv):
    """Albedo the scene answers at points of the floor whose st is uv (st = (x, z))."""
    uv = np.asarray(uv, float)
    p = np.stack([uv[:, 0], np.zeros(len(uv)), uv[:, 1]], axis=1) - scene.origin
    d = np.tile([0.0, -1.0, 0.0], (len(p), 1))
    from usdlightvol.transport.trace import Tracer

    hits = Tracer(scene.vertices, scene.triangles).closest(p + [0, 1, 0], d)
    assert hits.hit.all()
    b1, b2 = scene.barycentrics(hits.prim, p)
    assert np.allclose(b1, hits.u, atol=1e-5) and np.allclose(b2, hits.v, atol=1e-5)  # Embree's u, v
    return scene.albedo_at(hits.prim, hits.u, hits.v)


# a 4 x 2 texture: texel (row, col) = (0.1 (col + 1), 0.2 (row + 1), 0.05); row 0 is the top (v = 1)
TEX = np.array([[[0.1 * (c + 1), 0.2 * (r + 1), 0.05] for c in range(4)] for r in range(2)], np.float32)


def texel(col, row_from_bottom):
    return TEX[1 - row_from_bottom, col]


def _floor_stage(tmp_path, **kw):
    write_image(tmp_path / "t.exr", TEX)
    st = new_stage(str(tmp_path / "s.usda"))
    # no volume: the filter width is the stage's diagonal / 200, far under one texel (level 0)
    uv_quad(
        st,
        "/Floor",
        FLOOR,
        kw.pop("uvs", FLOOR_ST),
        textured_material(st, "/M", "./t.exr", **kw),
        interpolation=kw.pop("interpolation", "faceVarying"),
    )
    return st


def test_texel_centres_and_bilinear_midpoints(tmp_path):
    scene = read_scene(_floor_stage(tmp_path, wrap=("clamp", "clamp")))
    # texel centres: u = (c + 0.5) / 4, v = (r + 0.5) / 2
    got = albedo_at_st(scene, [(0.125, 0.25), (0.875, 0.75), (0.375, 0.75)])
    assert np.allclose(got, [texel(0, 0), texel(3, 1), texel(1, 1)], atol=1e-3)
    # half way between texel centres: the mean of the two (and of four at a texel corner)
    got = albedo_at_st(scene, [(0.25, 0.25), (0.5, 0.5)])
    assert np.allclose(got[0], (texel(0, 0) + texel(1, 0)) / 2, atol=1e-3)
    assert np.allclose(got[1], (texel(1, 0) + texel(2, 0) + texel(1, 1) + texel(2, 1)) / 4, atol=1e-3)
    assert (
        "1 texture file read for lookups at hit points (bilinear, mip level from the voxel size)"
        in scene.approximations
    )
    assert not any("mean colour" in a for a in scene.approximations)


@pytest.mark.parametrize(
    "mode,expect",
    [
        ("repeat", lambda: texel(3, 0)),  # u = -0.125 wraps to 0.875
        ("clamp", lambda: texel(0, 0)),
        ("mirror", lambda: texel(0, 0)),  # mirrored to 0.125
        ("black", lambda: np.zeros(3)),
    ],
)
def test_wrap_modes_outside_the_unit_square(tmp_path, mode, expect):
    # st scaled so the floor spans u in [-0.25, 1.25] (u = 1.5 x - 0.25): x = 1 / 12 reads
    # u = -0.125 (a texel centre), x = 11 / 12 reads u = 1.125
    uvs = [(-0.25, 0), (-0.25, 1), (1.25, 1), (1.25, 0)]
    scene = read_scene(_floor_stage(tmp_path, wrap=(mode, "clamp"), uvs=uvs))
    got = albedo_at_st(scene, [(1 / 12, 0.25)])
    assert np.allclose(got[0], expect(), atol=1e-3)
    far = albedo_at_st(scene, [(11 / 12, 0.25)])
    assert np.allclose(
        far[0],
        {"repeat": texel(0, 0), "clamp": texel(3, 0), "mirror": texel(3, 0), "black": np.zeros(3)}[mode],
        atol=1e-3,
    )


def test_use_metadata_without_metadata_reads_black_outside(tmp_path):
    uvs = [(-0.25, 0), (-0.25, 1), (1.25, 1), (1.25, 0)]
    scene = read_scene(_floor_stage(tmp_path, uvs=uvs))  # wrapS/T fall back to useMetadata
    assert np.allclose(
        albedo_at_st(scene, [(1 / 12, 0.25), (0.5, 0.25)]), [np.zeros(3), (texel(1, 0) + texel(2, 0)) / 2], atol=1e-3
    )


def test_transform2d_scale_rotate_translate(tmp_path):
    # out = R(90) (scale * st) + translation, scale (0.5, 0.5), translation (0.6, 0.1):
    # st (a, b) -> (0.6 - 0.5 b, 0.1 + 0.5 a)
    scene = read_scene(_floor_stage(tmp_path, wrap=("clamp", "clamp"), transform=(90.0, (0.5, 0.5), (0.6, 0.1))))
    a, b = 0.3, 0.45
    u, v = 0.6 - 0.5 * b, 0.1 + 0.5 * a  # (0.375, 0.25): texel (1, 0)'s centre
    assert (u, v) == pytest.approx((0.375, 0.25))
    assert np.allclose(albedo_at_st(scene, [(a, b)])[0], texel(1, 0), atol=1e-3)


def test_indexed_facevarying_and_vertex_st(tmp_path):
    # indexed faceVarying: corner i reads uvs[indices[i]]; indices flip the floor in u
    write_image(tmp_path / "t.exr", TEX)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(st, "/M", "./t.exr", wrap=("clamp", "clamp"), varname="uvmap")
    uv_quad(st, "/Floor", FLOOR, [(0, 0), (0, 1), (1, 1), (1, 0)], mat, indices=[3, 2, 1, 0], varname="uvmap")
    scene = read_scene(st)
    # corner i reads uvs[3 - i]: (0, 0) -> (1, 0), (0, 1) -> (1, 1), ...: st = (1 - x, z)
    assert np.allclose(albedo_at_st(scene, [(0.125, 0.25), (0.625, 0.75)]), [texel(3, 0), texel(1, 1)], atol=1e-3)
    # vertex interpolation: one value per point
    st2 = new_stage(str(tmp_path / "s2.usda"))
    mat = textured_material(st2, "/M", "./t.exr", wrap=("clamp", "clamp"))
    uv_quad(st2, "/Floor", FLOOR, [(1, 0), (1, 1), (0, 1), (0, 0)], mat, interpolation="vertex")
    assert np.allclose(albedo_at_st(read_scene(st2), [(0.125, 0.25)])[0], texel(3, 0), atol=1e-3)


def test_uniform_and_constant_st_read_one_texel(tmp_path):
    write_image(tmp_path / "t.exr", TEX)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(st, "/M", "./t.exr", wrap=("clamp", "clamp"))
    uv_quad(st, "/Floor", FLOOR, [(0.625, 0.75)], mat, interpolation="uniform")
    got = albedo_at_st(read_scene(st), [(0.1, 0.1), (0.9, 0.6)])
    assert np.allclose(got, [texel(2, 1)] * 2, atol=1e-3)


def test_srgb_raw_and_auto_decoding(tmp_path):
    px = np.full((1, 1, 4), [128, 64, 255, 128], np.uint8)
    write_image(tmp_path / "e.png", px, oiio.UINT8)

    def srgb(c):
        return ((c + 0.055) / 1.055) ** 2.4

    lin = np.array([srgb(128 / 255), srgb(64 / 255), 1.0])
    raw = np.array([128, 64, 255]) / 255
    for cs, want in (("sRGB", lin), ("raw", raw), ("auto", lin), (None, lin)):
        st = new_stage(str(tmp_path / f"s_{cs}.usda"))
        uv_quad(st, "/Floor", FLOOR, FLOOR_ST, textured_material(st, "/M", "./e.png", colour_space=cs))
        assert np.allclose(albedo_at_st(read_scene(st), [(0.5, 0.5)])[0], want, atol=2e-3), cs


def test_alpha_is_never_decoded(tmp_path):
    px = np.full((1, 1, 4), [255, 255, 255, 128], np.uint8)
    write_image(tmp_path / "a.png", px, oiio.UINT8)
    st = new_stage(str(tmp_path / "s.usda"))
    uv_quad(
        st,
        "/Floor",
        FLOOR,
        FLOOR_ST,
        textured_material(st, "/M", "./a.png", colour_space="sRGB", alpha_to_opacity=True),
    )
    scene = read_scene(st)
    o = scene.surface.materials[0].opacity.mean()
    assert o == pytest.approx([128 / 255], abs=1e-3)


def test_udim_tiles(tmp_path):
    write_image(tmp_path / "tiles.1001.exr", np.full((2, 2, 3), [0.9, 0.1, 0.0], np.float32))
    write_image(tmp_path / "tiles.1002.exr", np.full((2, 2, 3), [0.0, 0.2, 0.7], np.float32))
    write_image(tmp_path / "tiles.1011.exr", np.full((2, 2, 3), [0.3, 0.3, 0.3], np.float32))
    st = new_stage(str(tmp_path / "s.usda"))
    uv_quad(st, "/Floor", FLOOR, [(0, 0), (0, 2), (2, 2), (2, 0)], textured_material(st, "/M", "./tiles.<UDIM>.exr"))
    scene = read_scene(st)
    got = albedo_at_st(scene, [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)])  # st = 2 (x, z)
    assert np.allclose(got, [[0.9, 0.1, 0.0], [0.0, 0.2, 0.7], [0.3, 0.3, 0.3], [0.0, 0.0, 0.0]], atol=1e-3)
    assert "1 UDIM texture set read (3 tiles)" in scene.approximations and not scene.warnings


def test_emission_texture_and_missing_primvar(tmp_path):
    write_image(tmp_path / "t.exr", TEX)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(st, "/M", "./t.exr", output="emissiveColor", wrap=("clamp", "clamp"))
    uv_quad(st, "/Floor", FLOOR, FLOOR_ST, mat)
    quad_prim = UsdGeom.Mesh.Define(st, "/NoSt")  # same material, no st: the texture's mean
    quad_prim.CreatePointsAttr([(0, 1, 0), (0, 1, 1), (1, 1, 1), (1, 1, 0)])
    quad_prim.CreateFaceVertexCountsAttr([4]), quad_prim.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    quad_prim.CreateSubdivisionSchemeAttr("none")
    UsdShade.MaterialBindingAPI.Apply(quad_prim.GetPrim()).Bind(mat)
    scene = read_scene(st)
    floor = np.nonzero(np.array(scene.prim_paths)[scene.prim_of] == "/Floor")[0]
    nost = np.nonzero(np.array(scene.prim_paths)[scene.prim_of] == "/NoSt")[0]
    uv = np.array([[0.875, 0.25]])
    p = np.stack([uv[:, 0], np.zeros(1), uv[:, 1]], axis=1) - scene.origin
    b = [scene.barycentrics(np.array([t]), p) for t in floor]
    t, (b1, b2) = next(
        (t, bb) for t, bb in zip(floor, b) if bb[0][0] >= 0 and bb[1][0] >= 0 and bb[0][0] + bb[1][0] <= 1
    )
    assert np.allclose(scene.emission_at(np.array([t]), b1, b2)[0], texel(3, 0), atol=1e-3)
    mean = TEX.reshape(-1, 3).mean(axis=0)
    assert np.allclose(scene.emission_at(nost[:1], np.array([0.3]), np.array([0.3]))[0], mean, atol=1e-4)
    assert "1 textured prim without primvar 'st': textures taken as their mean" in scene.approximations


# --------------------------------------------------------------------------------------------
# the coloured bounce


def _solid_angle_corner(a, b, h):
    """Solid angle of the rectangle [0, a] x [0, b] seen from height h above its corner."""
    return np.arctan(a * b / (h * np.sqrt(h * h + a * a + b * b)))


def _solid_angle(x0, x1, z0, z1, h):
    """Solid angle of the rectangle [x0, x1] x [z0, z1] (positions relative to the point's foot)."""

    def f(x, z):
        return np.sign(x) * np.sign(z) * _solid_angle_corner(abs(x), abs(z), h)

    return f(x1, z1) - f(x0, z1) - f(x1, z0) + f(x0, z0)


def _red_green_floor(tmp_path, output):
    """Floor [-1, 1]^2 on y = 0, facing up; texture 256 x 4: left half (x < 0) red, right green."""
    img = np.zeros((4, 256, 3), np.float32)
    img[:, :128, 0] = 1.0
    img[:, 128:, 1] = 1.0
    write_image(tmp_path / "rg.exr", img)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = textured_material(
        st,
        "/M",
        "./rg.exr",
        output=output,
        wrap=("clamp", "clamp"),
        diffuse=(0.0, 0.0, 0.0) if output == "emissiveColor" else None,
    )
    corners = [(-1, 0, -1), (-1, 0, 1), (1, 0, 1), (1, 0, -1)]
    uv_quad(st, "/Floor", corners, [(0, 0), (0, 1), (1, 1), (1, 0)], mat)
    return st


H = 0.3
PROBES = np.array([[-0.5, H, 0.0], [0.5, H, 0.0]])


def _coloured(L0):
    """Per probe: (red, green) radiance the floor adds (blue: what every channel shares)."""
    return L0[:, 0] - L0[:, 2], L0[:, 1] - L0[:, 2]


def _expected_halves():
    """Per probe: solid angles of the red (x < 0) and green (x > 0) halves."""
    red = np.array([_solid_angle(-1 - x, 0 - x, -1, 1, H) for x in PROBES[:, 0]])
    green = np.array([_solid_angle(0 - x, 1 - x, -1, 1, H) for x in PROBES[:, 0]])
    return red, green


def test_red_and_green_halves_light_the_probes_above_them_in_their_own_colour(tmp_path):
    """A sun of irradiance E straight down on a floor of albedo (1, 0, 0) | (0, 1, 0): the
    floor's radiance is albedo E / pi, so a probe's L0 gains E / (4 pi^2) x the solid angle
    of each half in that half's colour (one bounce: nothing else to hit)."""
    st = _red_green_floor(tmp_path, "diffuseColor")
    E = 2.0
    sun = place(UsdLux.DistantLight.Define(st, "/Sun"), rotate=(-90, 0, 0))
    sun.CreateIntensityAttr(E), sun.CreateAngleAttr(0.0)
    L0, _, res = probe_sh(st, PROBES, samples=2048, seed=3)
    red, green = _coloured(L0)
    want_r, want_g = (E / (4 * np.pi**2)) * np.array(_expected_halves())
    se = np.sqrt(res.se_L0[:, 0] ** 2 + res.se_L0[:, 2] ** 2)
    assert np.allclose(L0[:, 2], E / (4 * np.pi), rtol=1e-9)  # blue: the sun alone (no blue texels)
    assert within_sigmas(red, want_r, se, 4, slack=0.01 * want_r), (red, want_r, se)
    assert within_sigmas(green, want_g, se, 4, slack=0.01 * want_g), (green, want_g, se)
    assert red[0] > 2 * green[0] and green[1] > 2 * red[1]  # each half in its own colour


def test_emissive_halves_light_the_probes_in_their_own_colour(tmp_path):
    """The same floor emitting texel radiance Le (light sampled and hit, MIS): L0 gains
    Le / (4 pi) x the solid angle of each half."""
    st = _red_green_floor(tmp_path, "emissiveColor")
    L0, _, res = probe_sh(st, PROBES, samples=2048, seed=5)
    want_r, want_g = np.array(_expected_halves()) / (4 * np.pi)
    se_r, se_g = res.se_L0[:, 0], res.se_L0[:, 1]
    assert np.allclose(L0[:, 2], 0.0)
    assert within_sigmas(L0[:, 0], want_r, se_r, 4, slack=0.01 * want_r), (L0[:, 0], want_r, se_r)
    assert within_sigmas(L0[:, 1], want_g, se_g, 4, slack=0.01 * want_g), (L0[:, 1], want_g, se_g)


def test_mip_level_from_the_voxel_size_filters_a_fine_checker(tmp_path):
    """A 64 x 64 black-and-white checker on a 1 m floor under voxels of 0.25 m: the filter is 16
    texels wide (voxel x texels per metre), mip level 4, where every texel is the mean of a
    16 x 16 block: exactly 0.5 everywhere; the finer levels are never read, so they are freed."""
    img = np.repeat((np.add.outer(np.arange(64), np.arange(64)) % 2).astype(np.float32)[:, :, None], 3, axis=2)
    write_image(tmp_path / "c.exr", img)
    st = new_stage(str(tmp_path / "s.usda"))
    from tests.support.scenes import volume

    volume(st, "/V", centre=(0.5, 0.5, 0.5), size=(1, 1, 1), resolution=(4, 4, 4))
    uv_quad(st, "/Floor", FLOOR, FLOOR_ST, textured_material(st, "/M", "./c.exr", wrap=("repeat", "repeat")))
    scene = read_scene(st)
    rng = np.random.default_rng(1)
    got = albedo_at_st(scene, rng.uniform(0.02, 0.98, (50, 2)))
    assert np.allclose(got, 0.5, atol=1e-3)
    image = scene.surface.materials[0].albedo.textures()[0].file.images[0]
    assert [lv is None for lv in image.levels[:5]] == [True] * 4 + [False]


def test_materialx_image_node_reads_st_with_its_address_modes(tmp_path):
    """standard_surface base_color from an ND_image_color3 (texcoord unconnected: primvar st),
    uaddressmode clamp and vaddressmode periodic; base 1."""
    write_image(tmp_path / "t.exr", TEX)
    st = new_stage(str(tmp_path / "s.usda"))
    mat = UsdShade.Material.Define(st, "/M")
    sh = UsdShade.Shader.Define(st, "/M/Surface")
    sh.CreateIdAttr("ND_standard_surface_surfaceshader")
    sh.CreateInput("base", Sdf.ValueTypeNames.Float).Set(1.0)
    image = UsdShade.Shader.Define(st, "/M/Image")
    image.CreateIdAttr("ND_image_color3")
    image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath("./t.exr"))
    image.CreateInput("uaddressmode", Sdf.ValueTypeNames.String).Set("clamp")
    image.CreateInput("vaddressmode", Sdf.ValueTypeNames.String).Set("periodic")
    sh.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).ConnectToSource(image.ConnectableAPI(), "out")
    mat.CreateSurfaceOutput("mtlx").ConnectToSource(sh.ConnectableAPI(), "out")
    # st = (1.5 x - 0.25, 2 z - 0.5): x = 1 / 12 reads u = -0.125 (clamped to column 0);
    # z = 1 / 8 reads v = -0.25, periodic: v = 0.75 (the centre of row 1 from the bottom)
    uv_quad(st, "/Floor", FLOOR, [(-0.25, -0.5), (-0.25, 1.5), (1.25, 1.5), (1.25, -0.5)], mat)
    got = albedo_at_st(read_scene(st), [(1 / 12, 1 / 8), (0.5, 0.5)])
    assert np.allclose(got[0], texel(0, 1), atol=1e-3)
    assert np.allclose(got[1], (texel(1, 0) + texel(2, 0) + texel(1, 1) + texel(2, 1)) / 4, atol=1e-3)


def test_a_mirrored_prim_keeps_its_texture_where_it_was_authored(tmp_path):
    """scale (-1, 1, 1) flips the triangles' winding (to keep their front); the corners' st
    must follow: world (-x, 0, z) reads the texel of local (x, 0, z)."""
    st = _floor_stage(tmp_path, wrap=("clamp", "clamp"))
    UsdGeom.XformCommonAPI(st.GetPrimAtPath("/Floor")).SetScale(Gf.Vec3f(-1, 1, 1))
    scene = read_scene(st)
    assert np.allclose(scene.normals(), [0, 1, 0])
    pts = np.array([[-0.125, 0.0, 0.25], [-0.625, 0.0, 0.75]]) - scene.origin
    from usdlightvol.transport.trace import Tracer

    hits = Tracer(scene.vertices, scene.triangles).closest(pts + [0, 1, 0], np.tile([0.0, -1.0, 0.0], (2, 1)))
    got = scene.albedo_at(hits.prim, hits.u, hits.v)
    assert np.allclose(got, [texel(0, 0), texel(2, 1)], atol=1e-3)
