"""evaluate.py beyond the sampling (tests/store/test_atlas_sampling.py): which prims count as baked, the
face tolerance, normals, point light volumes on top, a missing atlas, and a rewritten atlas."""

import os

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from usdlightvol import BakeError
from usdlightvol.runtime import pointlights
from usdlightvol.runtime.evaluate import INSIDE_TOLERANCE, baked_volumes, evaluate, evaluate_sh
from usdlightvol.store import atlas
from usdlightvol.usd import schema

T = Sdf.ValueTypeNames


def _constant_volume(tmp_path, st, path, L0, L1, world, name="atlas.exr"):
    """A baked 2x2x2 volume of constant SH (so trilinear sampling returns it exactly)."""
    at = atlas.build([(path, (2, 2, 2), np.tile(L0, (8, 1)), np.tile(L1, (8, 1, 1)))])
    file = str(tmp_path / name)
    atlas.write(file, at)
    prim = st.DefinePrim(path, "Xform")
    xf = UsdGeom.Xformable(prim)  # the volume stays where it was baked
    op = xf.GetOrderedXformOps()[0] if xf.GetOrderedXformOps() else xf.AddTransformOp()
    op.Set(Gf.Matrix4d(*np.asarray(world).ravel().tolist()))
    prim.CreateAttribute(schema.WORLD_TO_LOCAL, T.Matrix4d).Set(Gf.Matrix4d(*np.linalg.inv(world).ravel().tolist()))
    prim.CreateAttribute(schema.ATLAS_FILE, T.Asset).Set(Sdf.AssetPath(file))
    prim.CreateAttribute(schema.UVW_MIN, T.Float3Array).Set([tuple(e[0]) for e in at.entries[0]])
    prim.CreateAttribute(schema.UVW_SCALE, T.Float3Array).Set([tuple(e[1]) for e in at.entries[0]])
    return prim


def _box(size, offset):
    m = np.diag([*size, 1.0])
    m[3, :3] = offset
    return m


L0 = np.array([0.5, 0.25, 0.125])
L1 = np.array([[0.125, -0.25, 0.0625], [0.0, 0.125, 0.0], [-0.0625, 0.0, 0.125]])  # exact in half floats


def test_evaluate_normalises_normals_and_broadcasts_one(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    pts = np.array([[0.1, 0.2, 0.3], [-0.5, 0.4, 0.0]])
    n = np.array([[0.0, 3.0, 4.0], [2.0, 0.0, 0.0]])
    unit = n / np.linalg.norm(n, axis=1, keepdims=True)
    assert np.allclose(evaluate(st, pts, n), L0 + unit @ L1.T, rtol=0, atol=1e-12)
    assert np.allclose(evaluate(st, pts, [0.0, 0.0, -2.0]), np.tile(L0 - L1[:, 2], (2, 1)), rtol=0, atol=1e-12)
    with pytest.raises(BakeError, match="zero length"):  # zero normals: refused
        evaluate(st, pts, [[0.0, 0.0, 0.0]] * 2)


def test_faces_count_inside_within_the_tolerance_only(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 4, 6), (1, 2, 3)))
    half = np.array([1.0, 2.0, 3.0])
    centre = np.array([1.0, 2.0, 3.0])
    tol = INSIDE_TOLERANCE
    local = np.array(
        [
            [0.5, 0, 0],
            [0, -0.5, 0],
            [0, 0, 0.5 + 0.5 * tol],
            [0.5 + 2 * tol, 0, 0],
            [0, -0.5 - 2 * tol, 0],
            [0.49, 0.49, -0.49],
        ]
    )
    L0s, L1s = evaluate_sh(st, centre + local * 2 * half)
    inside = np.array([True, True, True, False, False, True])
    assert np.allclose(L0s[inside], L0) and np.all(L0s[~inside] == 0) and np.all(L1s[~inside] == 0)
    assert np.allclose(L1s[inside], L1)


def test_only_prims_with_an_authored_atlas_are_baked(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    st.DefinePrim("/Unbaked", "Xform").CreateAttribute(schema.ATLAS_FILE, T.Asset)  # no value
    st.DefinePrim("/Plain", "Xform")
    assert [str(p.GetPath()) for p in baked_volumes(st)] == ["/V"]
    assert np.allclose(evaluate_sh(st, [[0, 0, 0]])[0], L0)


def test_stage_given_by_path_and_a_missing_atlas(tmp_path):
    st = Usd.Stage.CreateNew(str(tmp_path / "s.usda"))
    prim = _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    st.GetRootLayer().Save()
    assert np.allclose(evaluate_sh(str(tmp_path / "s.usda"), [[0, 0, 0]])[0], L0)
    assert np.allclose(evaluate_sh(tmp_path / "s.usda", [[0, 0, 0]])[0], L0)
    prim.GetAttribute(schema.ATLAS_FILE).Set(Sdf.AssetPath("./gone.exr"))
    with pytest.raises(BakeError, match="/V.*gone.exr"):
        evaluate_sh(st, [[0, 0, 0]])


def test_a_rewritten_atlas_is_read_again(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    assert np.allclose(evaluate_sh(st, [[0, 0, 0]])[0], L0)
    _constant_volume(tmp_path, st, "/V", 2 * L0, L1, _box((2, 2, 2), (0, 0, 0)))
    path = str(tmp_path / "atlas.exr")
    st_ = os.stat(path)
    os.utime(path, ns=(st_.st_atime_ns, st_.st_mtime_ns + 10**9))  # a new modification time
    assert np.allclose(evaluate_sh(st, [[0, 0, 0]])[0], 2 * L0)


def _packed_light(st, path, position):
    light = UsdLux.SphereLight.Define(st, path)
    light.CreateRadiusAttr(0.1)
    light.CreateIntensityAttr(5.0)
    UsdGeom.XformCommonAPI(light).SetTranslate(Gf.Vec3d(*position))
    prim = light.GetPrim()
    prim.AddAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    prim.CreateAttribute(schema.PLV_RANGE, T.Float).Set(50.0)
    packed = pointlights.read_light(prim, UsdGeom.XformCache(), Usd.TimeCode.Default())
    pointlights.author(st.GetRootLayer(), packed, path)
    return packed


def test_point_light_volumes_add_to_the_volumes_and_everywhere_else(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    a = _packed_light(st, "/A", (0.5, 3.0, 0.0))
    b = _packed_light(st, "/B", (-2.0, 0.0, 1.0))
    hidden = _packed_light(st, "/Hidden", (0.0, -3.0, 0.0))
    UsdGeom.Imageable(st.GetPrimAtPath("/Hidden")).MakeInvisible()
    other = _packed_light(st, "/NoApi", (0.0, 0.0, -3.0))
    st.GetPrimAtPath("/NoApi").RemoveAppliedSchema(schema.POINT_LIGHT_VOLUME_API)
    pts = np.array([[0.2, 0.1, -0.3], [5.0, 5.0, 5.0]])  # in the volume, outside it
    got0, got1 = evaluate_sh(st, pts)
    p0, p1 = pointlights.evaluate_lights([a, b], pts)
    assert np.all(p0 > 0) and hidden.kind == other.kind == "point"
    assert np.allclose(got0, p0 + [L0, [0, 0, 0]], rtol=1e-6) and np.allclose(
        got1, p1 + [L1, np.zeros((3, 3))], rtol=1e-6
    )
    n = np.array([[0.0, 1.0, 0.0]] * 2)
    assert np.allclose(usdlightvol.evaluate(st, pts, n), got0 + np.einsum("ncj,nj->nc", got1, n))
    assert evaluate_sh(st, np.zeros((0, 3)))[0].shape == (0, 3)


def test_short_normals_are_normalised_too(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    got = evaluate(st, [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.25]])
    assert np.allclose(got[0], L0 + L1[:, 2], rtol=0, atol=1e-12)


def test_huge_and_subnormal_normals_are_normalised_without_overflow(tmp_path):
    """(1e300, 1e300, 0) overflows a plain |n| (inf: L1 dropped); scaled first it is (1, 1, 0)/sqrt 2."""
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    pts = np.zeros((3, 3))
    n = np.array([[1e300, 1e300, 0.0], [5e-324, 0.0, 0.0], [-1e-310, 0.0, 1e-310]])
    unit = np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 1.0]])
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    got = evaluate(st, pts, n)
    assert np.all(np.isfinite(got))
    assert np.allclose(got, L0 + unit @ L1.T, rtol=0, atol=1e-12)


@pytest.mark.parametrize("where", ["points", "normals"])
def test_complex_input_is_refused_not_truncated(tmp_path, where):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    pts, n = [[0.1, 0.0, 0.0]], [[0.0, 0.0, 1.0]]
    bad = [[0.1 + 1j, 0.0, 0.0]]
    args = (bad, n) if where == "points" else (pts, np.array(bad, dtype=complex))
    with pytest.raises(BakeError, match=f"{where} must be real numbers, got complex values"):
        evaluate(st, *args)


def test_the_tolerance_band_is_inclusive(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/V", L0, L1, np.eye(4))
    edge = 0.5 + INSIDE_TOLERANCE
    L0s, _ = evaluate_sh(st, [[edge, 0.0, 0.0], [0.0, -edge, 0.0], [np.nextafter(edge, 1.0), 0.0, 0.0]])
    assert np.allclose(L0s[:2], L0) and np.all(L0s[2] == 0)


def test_a_volume_holding_no_point_does_not_stop_the_others(tmp_path):
    st = Usd.Stage.CreateInMemory()
    _constant_volume(tmp_path, st, "/Far", 2 * L0, L1, _box((1, 1, 1), (100, 0, 0)), name="far.exr")
    _constant_volume(tmp_path, st, "/Here", L0, L1, _box((2, 2, 2), (0, 0, 0)))
    assert np.allclose(evaluate_sh(st, [[0.0, 0.0, 0.0]])[0], L0)
