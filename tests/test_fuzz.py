"""Fuzzing stage reading and the bake with hypothesis: clean errors only, finite outputs."""
import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st
from pxr import Gf, Sdf, UsdGeom, UsdLux

import usdlightvol
from scenes import new_stage, place, volume
from usdlightvol import BakeError
from usdlightvol.integrate import ProbeIntegrator
from usdlightvol.scene import read_scene
from usdlightvol.trace import Tracer

finite = st.floats(-1e3, 1e3, allow_nan=False)
wild = st.one_of(finite, st.sampled_from([0.0, -0.0, 1e-30, 1e30, float("nan"), float("inf"), -float("inf")]))
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow],
                derandomize=True)


def _light(stage, kind, path, params):
    cls = {"sphere": UsdLux.SphereLight, "rect": UsdLux.RectLight, "disk": UsdLux.DiskLight,
           "cylinder": UsdLux.CylinderLight, "distant": UsdLux.DistantLight, "dome": UsdLux.DomeLight}[kind]
    light = cls.Define(stage, path)
    intensity, exposure, size, x, y, z, rot = params
    light.CreateIntensityAttr(intensity)
    light.CreateExposureAttr(float(np.clip(exposure, -20, 20)))
    light.CreateNormalizeAttr(bool(size > 0))
    for name in ("inputs:radius", "inputs:width", "inputs:height", "inputs:length", "inputs:angle"):
        attr = light.GetPrim().GetAttribute(name)
        if attr:
            attr.Set(float(size))
    if kind not in ("dome",):
        place(light, (x, y, z), (rot, 2 * rot, 0))


@FUZZ
@given(points=st.lists(st.tuples(wild, wild, wild), min_size=0, max_size=12),
       counts=st.lists(st.integers(-2, 6), min_size=0, max_size=6),
       indices=st.lists(st.integers(-3, 14), min_size=0, max_size=30),
       scale=st.tuples(wild, wild, wild),
       lights=st.lists(st.tuples(st.sampled_from(["sphere", "rect", "disk", "cylinder", "distant", "dome"]),
                                 st.tuples(wild, finite, wild, finite, finite, finite, finite)), max_size=3),
       res=st.tuples(st.integers(-1, 4), st.integers(-1, 4), st.integers(-1, 4)))
def test_fuzz_read_and_bake(points, counts, indices, scale, lights, res):
    stage = new_stage()
    m = UsdGeom.Mesh.Define(stage, "/M")
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in points])
    m.CreateFaceVertexCountsAttr(counts)
    m.CreateFaceVertexIndicesAttr(indices)
    UsdGeom.XformCommonAPI(m).SetScale(Gf.Vec3f(*[float(np.clip(s, -1e30, 1e30)) if np.isfinite(s) else 1.0 for s in scale]))
    for i, (kind, params) in enumerate(lights):
        _light(stage, kind, f"/L{i}", params)
    volume(stage, "/V", size=(2, 2, 2), resolution=res)
    try:
        scene = read_scene(stage)
    except BakeError as e:
        assert str(e)
        return
    tracer = Tracer(scene.vertices, scene.triangles)
    out = ProbeIntegrator(scene, tracer, 4, 0, threads=1, max_depth=8).run(
        scene.volumes[0].centres_world() - scene.origin, "/V")
    assert np.all(np.isfinite(out.L0)) and np.all(np.isfinite(out.L1))


@FUZZ
@given(attr=st.sampled_from(["lightVolume:resolution", "lightVolume:voxelsPerMeter", "lightVolume:bake",
                             "lightVolume:adaptiveResolution"]),
       value=st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.booleans(), st.text(max_size=3)),
       type_name=st.sampled_from(["int", "float", "bool", "string", "int3", "double"]))
def test_fuzz_volume_attribute_types(attr, value, type_name):
    stage = new_stage()
    prim = volume(stage, "/V")
    vt = getattr(Sdf.ValueTypeNames, {"int": "Int", "float": "Float", "bool": "Bool", "string": "String",
                                      "int3": "Int3", "double": "Double"}[type_name])
    try:
        prim.CreateAttribute(attr, vt).Set(value)
    except Exception:
        return                                          # USD refused the value itself
    try:
        scene = read_scene(stage)
    except BakeError as e:
        assert "/V" in str(e)
        return
    assert all(r >= 1 for r in scene.volumes[0].resolution)
