"""evaluate.py's input checks and messages on an in-memory stage (no bake: the checks run before
the stage is read), with the exact counts and indices the messages give.  Written to kill
surviving mutants (docs/mutation.md); tests/api/test_api.py checks the same through a baked stage."""

import os

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import usdlightvol
from tests.runtime.test_evaluate import L0, L1, _box, _constant_volume
from usdlightvol import BakeError
from usdlightvol.runtime import pointlights
from usdlightvol.runtime.evaluate import evaluate_sh
from usdlightvol.store import atlas, shadowatlas
from usdlightvol.usd import schema


@pytest.fixture()
def stage():
    return Usd.Stage.CreateInMemory()


@pytest.mark.parametrize(
    "points, normals, message",
    [
        (
            [[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0]],
            [0, 1, 0],
            "points: 2 row(s) are not finite (NaN or Inf), the first at index 1: [nan, 0.0, 0.0]",
        ),
        (np.zeros((3, 5)), [0, 1, 0], "points must have shape (N, 3), got (3, 5) (transposed? pass points.T)"),
        (np.zeros((3, 3, 5)), [0, 1, 0], "points must have shape (N, 3), got (3, 3, 5)"),
        (np.zeros((4, 2)), [0, 1, 0], "points must have shape (N, 3), got (4, 2)"),
        (np.zeros(3), [0, 1, 0], "points must have shape (N, 3), got (3,)"),
        (
            np.zeros((1, 3)),
            np.zeros((1, 4)),
            "normals must have shape (1, 3) (one per point) or (3,) (one for all), got (1, 4)",
        ),
        (
            np.zeros((3, 3)),
            np.zeros((3, 4)),
            "normals must have shape (3, 3) (one per point) or (3,) (one for all), "
            "got (3, 4) (transposed? pass points.T)",
        ),
        ("abc", [0, 1, 0], "points must be numbers in an (N, 3) array, got str"),
        (
            np.zeros((5, 3)),
            [[0, 2, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 3]],
            "normals: 2 normal(s) have zero length, the first at index 1",
        ),
        (
            np.zeros((2, 3)),
            np.zeros((3, 3)),
            "normals must have shape (2, 3) (one per point) or (3,) (one for all), got (3, 3)",
        ),
        (
            np.zeros((2, 3)),
            [0, np.nan, 0],
            "normals: 2 row(s) are not finite (NaN or Inf), the first at index 0: [0.0, nan, 0.0]",
        ),
    ],
)
def test_bad_inputs_give_the_exact_message(stage, points, normals, message):
    with pytest.raises(BakeError) as e:
        usdlightvol.evaluate(stage, points, normals)
    assert str(e.value) == message


def test_one_normal_as_3_or_1x3_is_broadcast_and_a_3x3_is_one_per_point(stage, tmp_path):
    _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    pts = np.zeros((3, 3))
    n = np.array([0.0, 0.0, 2.0])
    want = L0 + L1 @ np.array([0.0, 0.0, 1.0])
    for normals in (n, n[None, :]):
        assert np.allclose(usdlightvol.evaluate(stage, pts, normals), want, rtol=1e-12)
    per_point = np.eye(3) * 5.0
    assert np.allclose(usdlightvol.evaluate(stage, pts, per_point), L0 + L1.T, rtol=1e-12)


def test_a_stage_of_another_type_is_named():
    with pytest.raises(BakeError) as e:
        usdlightvol.evaluate(42, [[0, 0, 0]], [0, 1, 0])
    assert str(e.value) == "stage must be a Usd.Stage or a file path, got int"


def test_an_atlas_that_vanishes_after_resolving_is_named(tmp_path):
    """_atlas is reached with resolved paths; a file removed since is a BakeError naming it."""
    from usdlightvol.runtime.evaluate import _atlas

    with pytest.raises(BakeError) as e:
        _atlas(str(tmp_path / "gone.exr"))
    assert str(e.value) == f"{tmp_path / 'gone.exr'}: cannot read atlas: No such file or directory"


def test_the_atlas_cache_follows_the_files_time_and_size(stage, tmp_path):
    """A rewrite of the same byte size with a new time is read again, and so is one of another
    size with the old time (the cache key is path, mtime and size)."""
    file = tmp_path / "atlas.exr"
    _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], L0)
    size, t0 = os.path.getsize(file), os.stat(file).st_mtime_ns
    _constant_volume(tmp_path, stage, "/V", 2 * L0, 2 * L1, _box((2, 2, 2), (0, 0, 0)))
    assert os.path.getsize(file) == size  # all values doubled: same bytes count
    os.utime(file, ns=(t0 + 10**9, t0 + 10**9))
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], 2 * L0)
    _constant_volume(tmp_path, stage, "/V", 4 * L0, L1, _box((2, 2, 2), (0, 0, 0)))
    assert os.path.getsize(file) != size
    os.utime(file, ns=(t0 + 10**9, t0 + 10**9))  # the time of the previous file
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], 4 * L0)


# ---------------------------------------------------------------------------------------------
# The authored transforms and island bounds


RZ90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # row vectors: x -> y


def _rotated_volume(tmp_path, stage, baked_rotation=None):
    """A volume baked and still standing rotated 90 degrees about Z (scale 2)."""
    world = np.eye(4)
    world[:3, :3] = 2.0 * RZ90
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, world)
    if baked_rotation is not None:
        prim.CreateAttribute(schema.BAKED_ROTATION, Sdf.ValueTypeNames.Matrix3d).Set(
            Gf.Matrix3d(*np.asarray(baked_rotation, float).ravel().tolist())
        )
    return prim


def test_baked_rotation_turns_the_lighting_with_the_volume(stage, tmp_path):
    """Authored bakedRotation R_b, current rotation R: L1 is turned by R_b^T R.  Baked at R itself
    gives the atlas's L1; baked unrotated (identity), the lighting turns with the volume (+x -> +y);
    a rotation written with 6 digits (DCC precision) is accepted."""
    _rotated_volume(tmp_path, stage)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1, atol=1e-12)  # from worldToLocal
    prim = _rotated_volume(tmp_path, stage, RZ90)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1, atol=1e-12)
    prim.GetAttribute(schema.BAKED_ROTATION).Set(Gf.Matrix3d(1.0))
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1 @ RZ90, atol=1e-12)
    c, s, s2 = 0.866025, 0.5, 0.5000004  # 30 degrees, ~6 digits
    prim.GetAttribute(schema.BAKED_ROTATION).Set(Gf.Matrix3d(c, s, 0, -s2, c, 0, 0, 0, 1))
    r30 = np.array([[c, s, 0], [-s2, c, 0], [0, 0, 1]])
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1 @ (r30.T @ RZ90), atol=1e-9)


@pytest.mark.parametrize(
    "value, message",
    [
        (2.0 * np.eye(3), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
        (1.2 * np.eye(3), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
        (np.full((3, 3), np.nan), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
    ],
)
def test_a_bad_baked_rotation_is_named(stage, tmp_path, value, message):
    _rotated_volume(tmp_path, stage, value)
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == message


def test_baked_rotation_of_another_shape_is_named(stage, tmp_path):
    prim = _rotated_volume(tmp_path, stage)
    prim.CreateAttribute(schema.BAKED_ROTATION, Sdf.ValueTypeNames.DoubleArray).Set([1.0, 0.0, 0.0, 1.0])
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: lightVolume:bakedRotation is not a 3x3 matrix (re-bake the stage)"


def test_a_bad_world_to_local_or_island_bounds_is_named(stage, tmp_path):
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    good = prim.GetAttribute(schema.WORLD_TO_LOCAL).Get()
    prim.GetAttribute(schema.WORLD_TO_LOCAL).Set(Gf.Matrix4d(1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: lightVolume:worldToLocal is not finite or singular (re-bake the stage)"
    prim.RemoveProperty(schema.WORLD_TO_LOCAL)
    prim.CreateAttribute(schema.WORLD_TO_LOCAL, Sdf.ValueTypeNames.Double).Set(1.0)
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: lightVolume:worldToLocal is not a 4x4 matrix (re-bake the stage)"
    prim.RemoveProperty(schema.WORLD_TO_LOCAL)
    prim.CreateAttribute(schema.WORLD_TO_LOCAL, Sdf.ValueTypeNames.Matrix4d).Set(good)
    uvw = prim.GetAttribute(schema.UVW_MIN)
    good_uvw = uvw.Get()
    uvw.Set([(0.1, 0.1, 0.1), (float("nan"), 0.2, 0.2), (0.3, 0.3, 0.3)])
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: lightVolume:atlas:uvwMin must be three float3 values (re-bake the stage)"
    uvw.Set(good_uvw[:2])
    with pytest.raises(BakeError, match="uvwMin must be three float3"):
        evaluate_sh(stage, [[0, 0, 0]])


def test_an_invisible_volume_is_not_evaluated(stage, tmp_path):
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    UsdGeom.Imageable(prim).MakeInvisible()
    with pytest.warns(UserWarning, match="no baked light volumes"):
        L0_, L1_ = evaluate_sh(stage, [[0, 0, 0]])
    assert np.all(L0_ == 0) and np.all(L1_ == 0)
    _constant_volume(tmp_path, stage, "/W", 2 * L0, L1, _box((2, 2, 2), (10, 0, 0)), name="w.exr")
    L0_, _ = evaluate_sh(stage, [[0, 0, 0], [10, 0, 0]])  # the next volume still counts
    assert np.all(L0_[0] == 0) and np.allclose(L0_[1], 2 * L0)


def test_a_missing_atlas_and_a_singular_current_transform_are_named(stage, tmp_path):
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    prim.GetAttribute(schema.ATLAS_FILE).Set(Sdf.AssetPath("./gone.exr"))
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: atlas file not found: ./gone.exr"
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    UsdGeom.Xformable(prim).GetOrderedXformOps()[0].Set(Gf.Matrix4d(0.0))
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == "/V: the current world transform is not finite or singular"


def test_evaluate_passes_the_mode_and_the_time_on(stage, tmp_path):
    from usdlightvol.runtime import modes

    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    n = np.array([[0.0, 0.0, 1.0]])
    for mode in ("linear", "geomerics", "zh3"):
        want = modes.evaluate(L0[None], L1[None], n, mode)
        assert np.allclose(usdlightvol.evaluate(stage, [[0, 0, 0]], n, mode=mode), want, rtol=1e-12)
    assert not np.allclose(
        modes.evaluate(L0[None], L1[None], n, "zh3"), modes.evaluate(L0[None], L1[None], n, "linear")
    )
    op = UsdGeom.Xformable(prim).GetOrderedXformOps()[0]  # moved to x = 10 at time 5
    moved = _box((2, 2, 2), (10, 0, 0))
    op.Set(Gf.Matrix4d(*moved.ravel().tolist()), 5.0)
    op.Set(Gf.Matrix4d(*_box((2, 2, 2), (0, 0, 0)).ravel().tolist()), 0.0)
    assert np.allclose(usdlightvol.evaluate(stage, [[10, 0, 0]], n, time=5), L0 + L1[:, 2], rtol=1e-12)
    assert np.all(usdlightvol.evaluate(stage, [[10, 0, 0]], n, time=0) == 0)


@pytest.mark.parametrize(
    "time, message",
    [
        (float("nan"), "time must be a finite number or None, got float nan"),
        ("1", "time must be a finite number or None, got str '1'"),
        (True, "time must be a finite number or None, got bool True"),
    ],
)
def test_a_bad_time_is_named(stage, time, message):
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]], time=time)
    assert str(e.value) == message


def test_evaluate_sh_names_its_points(stage):
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[np.nan, 0, 0]])
    assert str(e.value) == "points: 1 row(s) are not finite (NaN or Inf), the first at index 0: [nan, 0.0, 0.0]"


# ---------------------------------------------------------------------------------------------
# The volumes' run-time inputs as RuntimeVolume fields (tests/runtime/test_blend.py checks the blending
# itself on synthetic RuntimeVolumes; these check that runtime_volumes hands each input over)

T = Sdf.ValueTypeNames


def _inputs(prim, **values):
    """Author run-time inputs: weight, additive, color, intensity, smoothBlending (metres)."""
    names = {
        "weight": (schema.WEIGHT, T.Float),
        "additive": (schema.ADDITIVE, T.Bool),
        "color": (schema.COLOR, T.Color3f),
        "intensity": (schema.INTENSITY, T.Float),
        "smooth": (schema.SMOOTH_BLENDING, T.Float),
    }
    for key, value in values.items():
        name, type_name = names[key]
        prim.CreateAttribute(name, type_name).Set(Gf.Vec3f(*value) if key == "color" else value)
    return prim


def test_colour_times_intensity_tints_an_additive_volume_over_a_regular_one(stage, tmp_path):
    """An additive volume adds to the regular one it overlaps (hard edges: a second regular
    volume in its place would give the first one alone), its SH times colour x intensity."""
    _inputs(
        _constant_volume(tmp_path, stage, "/Add", L0, L1, _box((2, 2, 2), (0, 0, 0)), name="a.exr"),
        additive=True,
        color=(1.0, 0.5, 0.25),
        intensity=2.0,
        smooth=0.0,
    )
    _inputs(
        _constant_volume(tmp_path, stage, "/R", 2 * L0, 2 * L1, _box((2, 2, 2), (0, 0, 0)), name="r.exr"), smooth=0.0
    )
    tint = np.array([2.0, 1.0, 0.5])
    got0, got1 = evaluate_sh(stage, [[0.25, -0.5, 0.5]])
    assert np.allclose(got0[0], 2 * L0 + L0 * tint, rtol=0, atol=1e-12)
    assert np.allclose(got1[0], 2 * L1 + L1 * tint[:, None], rtol=0, atol=1e-12)


def test_weight_first_and_its_smooth_blending_fade_over_the_second(stage, tmp_path):
    """Two overlapping regular volumes: the higher weight (/Z, though its path sorts last) is
    A, faded over B by A's smoothBlending: 1 m per axis at metersPerUnit 1.  At x = 0.8 in a
    2 m box about the origin A's nearer face is 0.2 m away: mask 0.2 / 0.5 = 0.4 (y, z: 1 m
    from the faces, saturated to 1), so 0.4 A + 0.6 B."""
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    _inputs(
        _constant_volume(tmp_path, stage, "/Z", L0, L1, _box((2, 2, 2), (0, 0, 0)), name="z.exr"),
        weight=1.0,
        smooth=0.5,
    )
    _inputs(
        _constant_volume(tmp_path, stage, "/A", 2 * L0, 2 * L1, _box((2, 2, 2), (1, 0, 0)), name="a.exr"),
        weight=0.5,
        smooth=0.0,
    )
    got0, got1 = evaluate_sh(stage, [[0.8, 0.0, 0.0]])
    assert np.allclose(got0[0], 0.4 * L0 + 0.6 * 2 * L0, rtol=0, atol=1e-12)
    assert np.allclose(got1[0], 0.4 * L1 + 0.6 * 2 * L1, rtol=0, atol=1e-12)


def test_equal_volumes_are_taken_in_prim_path_order(stage, tmp_path):
    """Three regular volumes alike in weight and size, defined /C, /B, /A: the shader order
    is by path, so /A (hard edge: A alone) is taken, not the first one traversed."""
    for k, name in enumerate("CBA"):
        _inputs(
            _constant_volume(
                tmp_path, stage, f"/{name}", 2.0**k * L0, L1, _box((2, 2, 2), (0, 0, 0)), name=f"{name}.exr"
            ),
            smooth=0.0,
        )
    assert [str(p.GetPath()) for p in stage.Traverse()] == ["/C", "/B", "/A"]
    assert np.allclose(evaluate_sh(stage, [[0.0, 0.0, 0.0]])[0][0], 4 * L0, rtol=0, atol=1e-12)


def test_the_inputs_are_read_at_the_time_asked(stage, tmp_path):
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    attr = prim.CreateAttribute(schema.INTENSITY, T.Float)
    attr.Set(1.0)
    attr.Set(3.0, 5.0)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]], time=5)[0][0], 3 * L0, rtol=0, atol=1e-12)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0][0], L0, rtol=0, atol=1e-12)


def test_a_baked_prim_that_is_not_xformable_stays_where_it_was_baked(stage, tmp_path):
    """A Scope has no transform of its own: its volume is where worldToLocal puts it."""
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (10, 0, 0)))
    prim.SetTypeName("Scope")
    assert not prim.IsA(UsdGeom.Xformable)
    got0, _ = evaluate_sh(stage, [[10.5, 0.5, -0.5], [0.0, 0.0, 0.0]])
    assert np.allclose(got0[0], L0, rtol=0, atol=1e-12) and np.all(got0[1] == 0)


def test_an_atlas_file_that_is_not_an_asset_is_named(stage, tmp_path):
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    prim.RemoveProperty(schema.ATLAS_FILE)
    prim.CreateAttribute(schema.ATLAS_FILE, T.String).Set(str(tmp_path / "atlas.exr"))
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]])
    assert str(e.value) == f"/V: atlas file not found: {tmp_path / 'atlas.exr'}"


# ---------------------------------------------------------------------------------------------
# The no-bake warning, and the baked-shadow factors passed on to the point lights


def test_nothing_baked_warns_once_with_the_layer_named_at_the_callers_line(stage):
    import inspect

    with pytest.warns(UserWarning) as record:
        line = inspect.currentframe().f_lineno + 1
        got = usdlightvol.evaluate(stage, [[0, 0, 0]], [0, 0, 1])
    assert np.all(got == 0) and len(record) == 1
    w = record[0]
    # it names the caller of evaluate, not a line of the package; under mutmut each trampolined
    # call adds two frames of mutmut's (so there it names one of those, still outside the package)
    assert w.category is UserWarning and not w.filename.startswith(os.path.dirname(usdlightvol.__file__))
    if "mutmut" not in w.filename:
        assert (w.filename, w.lineno) == (__file__, line)
    assert str(w.message) == (
        f"{stage.GetRootLayer().identifier}: no baked light volumes and no packed point "
        "lights: evaluate gives zeros (run usdlightvol.bake first)"
    )


def test_a_file_stage_is_named_by_its_real_path(tmp_path, monkeypatch):
    """Opened by a relative path (the layer's identifier), the warning names the absolute one."""
    monkeypatch.chdir(tmp_path)
    created = Usd.Stage.CreateNew("s.usda")
    created.GetRootLayer().Save()
    with pytest.warns(UserWarning) as record:
        evaluate_sh("s.usda", [[0, 0, 0]])
    assert str(record[0].message).startswith(f"{tmp_path / 's.usda'}: no baked light volumes and no packed")


def _packed(stage, path, slot):
    """A packed point light (unit radiance, radius 0.1) at (0, 3, 0) with shadow slot `slot`."""
    prim = stage.DefinePrim(path, "SphereLight")
    prim.AddAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    light = pointlights.PackedLight(
        "point",
        np.array([0.0, 3.0, 0.0]),
        np.ones(3),
        50.0,
        size=0.1,
        path=path,
        baked_shadows=slot >= 0,
        shadow_slot=slot,
    )
    pointlights.author(stage.GetRootLayer(), light, path)
    return light


def _shadowed_volume(tmp_path, stage, mask):
    """_constant_volume with a constant baked-shadow mask (4 channels, exact in half floats)."""
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    sh = atlas.build([("/V", (2, 2, 2), np.tile(L0, (8, 1)), np.tile(L1, (8, 1, 1)))])
    both, entries = shadowatlas.add_islands(sh, [((2, 2, 2), np.tile(mask, (8, 1)))])
    atlas.write(str(tmp_path / "atlas.exr"), both)
    prim.GetAttribute(schema.UVW_MIN).Set([tuple(e[0]) for e in both.entries[0]])
    prim.GetAttribute(schema.UVW_SCALE).Set([tuple(e[1]) for e in both.entries[0]])
    prim.CreateAttribute(shadowatlas.SHADOW_UVW_MIN, T.Float3).Set(Gf.Vec3f(*entries[0][0]))
    prim.CreateAttribute(shadowatlas.SHADOW_UVW_SCALE, T.Float3).Set(Gf.Vec3f(*entries[0][1]))
    return prim


def test_a_volume_without_point_lights_does_not_warn(stage, tmp_path):
    import warnings

    _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], L0)


def test_point_lights_are_multiplied_by_their_baked_shadow_channel(stage, tmp_path):
    """Inside the volume the light of slot 1 gets mask channel 1 (0.25), the unshadowed light
    (slot -1) all of its light; outside every volume both are whole."""
    _shadowed_volume(tmp_path, stage, [0.5, 0.25, 0.75, 0.125])
    shadowed, free = _packed(stage, "/S", 1), _packed(stage, "/F", -1)
    pts = np.array([[0.25, 0.0, -0.5], [5.0, 0.0, 0.0]])
    s0, s1 = pointlights.evaluate_lights([shadowed], pts, dtype=np.float64)
    f0, f1 = pointlights.evaluate_lights([free], pts, dtype=np.float64)
    assert np.all(s0 > 0) and np.allclose(s0, f0)  # the same light, one of them shadowed
    got0, got1 = evaluate_sh(stage, pts)
    factor = np.array([0.25, 1.0])
    want0 = np.array([L0, np.zeros(3)]) + (factor[:, None] + 1.0) * s0
    want1 = np.array([L1, np.zeros((3, 3))]) + (factor[:, None, None] + 1.0) * s1
    assert np.allclose(got0, want0, rtol=1e-5, atol=0) and np.allclose(got1, want1, rtol=1e-5, atol=1e-12)
