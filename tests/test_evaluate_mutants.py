"""evaluate.py's input checks and messages on an in-memory stage (no bake: the checks run before
the stage is read), with the exact counts and indices the messages give.  Written to kill
surviving mutants (docs/mutation.md); tests/test_api.py checks the same through a baked stage."""
import os

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom

import usdlightvol
from test_evaluate import L0, L1, _box, _constant_volume
from usdlightvol import BakeError, schema
from usdlightvol.evaluate import evaluate_sh


@pytest.fixture()
def stage():
    return Usd.Stage.CreateInMemory()


@pytest.mark.parametrize("points, normals, message", [
    ([[0, 0, 0], [np.nan, 0, 0], [0, np.inf, 0]], [0, 1, 0],
     "points: 2 row(s) are not finite (NaN or Inf), the first at index 1: [nan, 0.0, 0.0]"),
    (np.zeros((3, 5)), [0, 1, 0], "points must have shape (N, 3), got (3, 5) (transposed? pass points.T)"),
    (np.zeros((3, 3, 5)), [0, 1, 0], "points must have shape (N, 3), got (3, 3, 5)"),
    (np.zeros((4, 2)), [0, 1, 0], "points must have shape (N, 3), got (4, 2)"),
    (np.zeros(3), [0, 1, 0], "points must have shape (N, 3), got (3,)"),
    (np.zeros((1, 3)), np.zeros((1, 4)), "normals must have shape (1, 3) (one per point) or (3,) (one for all), "
                                         "got (1, 4)"),
    (np.zeros((3, 3)), np.zeros((3, 4)), "normals must have shape (3, 3) (one per point) or (3,) (one for all), "
                                         "got (3, 4) (transposed? pass points.T)"),
    ("abc", [0, 1, 0], "points must be numbers in an (N, 3) array, got str"),
    (np.zeros((5, 3)), [[0, 2, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 3]],
     "normals: 2 normal(s) have zero length, the first at index 1"),
    (np.zeros((2, 3)), np.zeros((3, 3)), "normals must have shape (2, 3) (one per point) or (3,) (one for all), "
                                         "got (3, 3)"),
    (np.zeros((2, 3)), [0, np.nan, 0], "normals: 2 row(s) are not finite (NaN or Inf), the first at index 0: "
                                       "[0.0, nan, 0.0]"),
])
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
    from usdlightvol.evaluate import _atlas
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
    assert os.path.getsize(file) == size                                  # all values doubled: same bytes count
    os.utime(file, ns=(t0 + 10 ** 9, t0 + 10 ** 9))
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], 2 * L0)
    _constant_volume(tmp_path, stage, "/V", 4 * L0, L1, _box((2, 2, 2), (0, 0, 0)))
    assert os.path.getsize(file) != size
    os.utime(file, ns=(t0 + 10 ** 9, t0 + 10 ** 9))                      # the time of the previous file
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[0], 4 * L0)


# ---------------------------------------------------------------------------------------------
# The authored transforms and island bounds


RZ90 = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])    # row vectors: x -> y


def _rotated_volume(tmp_path, stage, baked_rotation=None):
    """A volume baked and still standing rotated 90 degrees about Z (scale 2)."""
    world = np.eye(4)
    world[:3, :3] = 2.0 * RZ90
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, world)
    if baked_rotation is not None:
        prim.CreateAttribute(schema.BAKED_ROTATION, Sdf.ValueTypeNames.Matrix3d).Set(
            Gf.Matrix3d(*np.asarray(baked_rotation, float).ravel().tolist()))
    return prim


def test_baked_rotation_turns_the_lighting_with_the_volume(stage, tmp_path):
    """Authored bakedRotation R_b, current rotation R: L1 is turned by R_b^T R.  Baked at R itself
    gives the atlas's L1; baked unrotated (identity), the lighting turns with the volume (+x -> +y);
    a rotation written with 6 digits (DCC precision) is accepted."""
    _rotated_volume(tmp_path, stage)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1, atol=1e-12)        # from worldToLocal
    prim = _rotated_volume(tmp_path, stage, RZ90)
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1, atol=1e-12)
    prim.GetAttribute(schema.BAKED_ROTATION).Set(Gf.Matrix3d(1.0))
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1 @ RZ90, atol=1e-12)
    c, s, s2 = 0.866025, 0.5, 0.5000004                                           # 30 degrees, ~6 digits
    prim.GetAttribute(schema.BAKED_ROTATION).Set(Gf.Matrix3d(c, s, 0, -s2, c, 0, 0, 0, 1))
    r30 = np.array([[c, s, 0], [-s2, c, 0], [0, 0, 1]])
    assert np.allclose(evaluate_sh(stage, [[0, 0, 0]])[1][0], L1 @ (r30.T @ RZ90), atol=1e-9)


@pytest.mark.parametrize("value, message", [
    (2.0 * np.eye(3), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
    (1.2 * np.eye(3), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
    (np.full((3, 3), np.nan), "/V: lightVolume:bakedRotation is not a finite rotation (re-bake the stage)"),
])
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
    L0_, _ = evaluate_sh(stage, [[0, 0, 0], [10, 0, 0]])                  # the next volume still counts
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
    from usdlightvol import modes
    prim = _constant_volume(tmp_path, stage, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    n = np.array([[0.0, 0.0, 1.0]])
    for mode in ("linear", "geomerics", "zh3"):
        want = modes.evaluate(L0[None], L1[None], n, mode)
        assert np.allclose(usdlightvol.evaluate(stage, [[0, 0, 0]], n, mode=mode), want, rtol=1e-12)
    assert not np.allclose(modes.evaluate(L0[None], L1[None], n, "zh3"), modes.evaluate(L0[None], L1[None], n, "linear"))
    op = UsdGeom.Xformable(prim).GetOrderedXformOps()[0]                  # moved to x = 10 at time 5
    moved = _box((2, 2, 2), (10, 0, 0))
    op.Set(Gf.Matrix4d(*moved.ravel().tolist()), 5.0)
    op.Set(Gf.Matrix4d(*_box((2, 2, 2), (0, 0, 0)).ravel().tolist()), 0.0)
    assert np.allclose(usdlightvol.evaluate(stage, [[10, 0, 0]], n, time=5), L0 + L1[:, 2], rtol=1e-12)
    assert np.all(usdlightvol.evaluate(stage, [[10, 0, 0]], n, time=0) == 0)


@pytest.mark.parametrize("time, message", [
    (float("nan"), "time must be a finite number or None, got float nan"),
    ("1", "time must be a finite number or None, got str '1'"),
    (True, "time must be a finite number or None, got bool True"),
])
def test_a_bad_time_is_named(stage, time, message):
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[0, 0, 0]], time=time)
    assert str(e.value) == message


def test_evaluate_sh_names_its_points(stage):
    with pytest.raises(BakeError) as e:
        evaluate_sh(stage, [[np.nan, 0, 0]])
    assert str(e.value) == "points: 1 row(s) are not finite (NaN or Inf), the first at index 0: [nan, 0.0, 0.0]"
