"""Point-light formulas (pointlights.py) where tests/test_pointlights.py left mutants alive: a spot
whose axis is not +-Z, points exactly on a spot's axis, and a sheared RectLight seen from behind
(docs/mutation.md)."""
import numpy as np
from pxr import Gf, UsdGeom

from test_pointlights import make_light, pack
from usdlightvol.lights import Shaping
from usdlightvol.pointlights import evaluate_lights


def test_spot_with_a_tilted_axis_follows_usdlux():
    prim = make_light("spot", translate=(0, 0, 0), rotate=(30.0, 40.0, 10.0), cone=30.0, softness=0.5, radius=0.01)
    light = pack(prim)
    axis = np.asarray(light.direction, float)
    assert abs(axis[2]) < 0.95 and abs(axis[0]) > 0.1 and abs(axis[1]) > 0.1
    shaping = Shaping(axis=axis, cone_angle=30.0, softness=0.5)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(3000, 3)) + 2.0 * axis
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    L0, _ = evaluate_lights([light], 5.0 * dirs)
    point = pack(make_light("point", translate=(0, 0, 0), rotate=(0, 0, 0), radius=0.01))
    P0, _ = evaluate_lights([point], 5.0 * dirs)
    f = shaping.factor(dirs)
    assert np.any((f[:, 0] > 0.05) & (f[:, 0] < 0.95))
    assert np.allclose(L0, P0 * f, rtol=1e-4, atol=1e-6 * P0.max())


def test_points_on_a_spots_axis_are_finite():
    prim = make_light("spot", translate=(0.3, -0.2, 0.1), rotate=(35.26439, 45.0, 0.0), cone=30.0, softness=0.5,
                      radius=0.05)
    light = pack(prim)
    axis = np.asarray(light.direction, float)
    t = np.geomspace(0.06, 50.0, 4000)
    pts = np.asarray(light.position)[None, :] + np.concatenate([t, -t])[:, None] * axis[None, :]
    for dtype in (np.float32, np.float64):
        L0, L1 = evaluate_lights([light], pts, dtype=dtype)
        assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
        assert np.all(L0[:4000] > 0) and np.all(L0[4000:] == 0)            # ahead lit, behind dark


def test_sheared_rect_is_one_sided():
    prim = make_light("rect", translate=(0, 0, 0), rotate=(0, 0, 0), width=2.0, height=1.0)
    UsdGeom.Xformable(prim).AddTransformOp(opSuffix="shear").Set(
        Gf.Matrix4d(1, 0, 0, 0, 0.6, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1))
    light = pack(prim)
    u, v = np.asarray(light.axis_u), np.asarray(light.axis_v)
    assert abs(u @ v) > 1e-3                                   # the quad model, not the rect
    n = np.asarray(light.direction, float)
    rng = np.random.default_rng(1)
    side = rng.uniform(-3, 3, size=(500, 3))
    h = side @ n
    L0, L1 = evaluate_lights([light], side)
    assert np.all(L0[h < -1e-3] == 0) and np.all(L1[h < -1e-3] == 0)
    assert np.all(L0[h > 1e-3] > 0)
