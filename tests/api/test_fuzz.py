"""Fuzzing stage reading and the bake with hypothesis: clean errors only, finite outputs."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pxr import Gf, Sdf, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import new_stage, place, volume
from usdlightvol import BakeError
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer

finite = st.floats(-1e3, 1e3, allow_nan=False)
wild = st.one_of(finite, st.sampled_from([0.0, -0.0, 1e-30, 1e30, float("nan"), float("inf"), -float("inf")]))
FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)


def _light(stage, kind, path, params):
    cls = {
        "sphere": UsdLux.SphereLight,
        "rect": UsdLux.RectLight,
        "disk": UsdLux.DiskLight,
        "cylinder": UsdLux.CylinderLight,
        "distant": UsdLux.DistantLight,
        "dome": UsdLux.DomeLight,
    }[kind]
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
@given(
    points=st.lists(st.tuples(wild, wild, wild), min_size=0, max_size=12),
    counts=st.lists(st.integers(-2, 6), min_size=0, max_size=6),
    indices=st.lists(st.integers(-3, 14), min_size=0, max_size=30),
    scale=st.tuples(wild, wild, wild),
    lights=st.lists(
        st.tuples(
            st.sampled_from(["sphere", "rect", "disk", "cylinder", "distant", "dome"]),
            st.tuples(wild, finite, wild, finite, finite, finite, finite),
        ),
        max_size=3,
    ),
    res=st.tuples(st.integers(-1, 4), st.integers(-1, 4), st.integers(-1, 4)),
)
def test_fuzz_read_and_bake(points, counts, indices, scale, lights, res):
    stage = new_stage()
    m = UsdGeom.Mesh.Define(stage, "/M")
    m.CreatePointsAttr([Gf.Vec3f(*p) for p in points])
    m.CreateFaceVertexCountsAttr(counts)
    m.CreateFaceVertexIndicesAttr(indices)
    UsdGeom.XformCommonAPI(m).SetScale(
        Gf.Vec3f(*[float(np.clip(s, -1e30, 1e30)) if np.isfinite(s) else 1.0 for s in scale])
    )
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
        scene.volumes[0].centres_world() - scene.origin, "/V"
    )
    assert np.all(np.isfinite(out.L0)) and np.all(np.isfinite(out.L1))


@FUZZ
@given(
    attr=st.sampled_from(
        ["lightVolume:resolution", "lightVolume:voxelsPerMeter", "lightVolume:bake", "lightVolume:adaptiveResolution"]
    ),
    value=st.one_of(st.integers(-5, 5), st.floats(allow_nan=True), st.booleans(), st.text(max_size=3)),
    type_name=st.sampled_from(["int", "float", "bool", "string", "int3", "double"]),
)
def test_fuzz_volume_attribute_types(attr, value, type_name):
    stage = new_stage()
    prim = volume(stage, "/V")
    vt = getattr(
        Sdf.ValueTypeNames,
        {"int": "Int", "float": "Float", "bool": "Bool", "string": "String", "int3": "Int3", "double": "Double"}[
            type_name
        ],
    )
    try:
        prim.CreateAttribute(attr, vt).Set(value)
    except Exception:
        return  # USD refused the value itself
    try:
        scene = read_scene(stage)
    except BakeError as e:
        assert "/V" in str(e)
        return
    assert all(r >= 1 for r in scene.volumes[0].resolution)


# -- issue 9: attribute types, CLI arguments and evaluate inputs at scale ---------------------
#
# Each property runs a few dozen cases in the default suite; test_fuzz_at_scale (slow) runs
# them with 10,000 cases in all.  Every case ends in exactly one of: success (finite results),
# or a one-line BakeError naming the prim / argument.  `event()` labels the outcomes, so
# `pytest -m slow tests/api/test_fuzz.py --hypothesis-show-statistics` prints how many ended how.

import atexit  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import tempfile  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402
from hypothesis import event as _event  # noqa: E402

OUTCOMES: Counter = Counter()


def event(label: str) -> None:
    """hypothesis.event, also counted in OUTCOMES for the at-scale summary."""
    OUTCOMES[label] += 1
    _event(label)


from pxr import Usd  # noqa: E402

from usdlightvol import cli, options  # noqa: E402
from usdlightvol.options import check_options  # noqa: E402
from usdlightvol.usd.inputs import check_stage  # noqa: E402

NUMBERS = [-(2.0**31), -1.0, -0.0, 0.0, 1e-30, 0.5, 1.0, 2.5, 3.0, 1e30, float("nan"), float("inf"), -float("inf")]
INTS = [-(2**31), -1, 0, 1, 2, 3, 2**31 - 1]
TYPED_VALUES = {
    "bool": st.booleans(),
    "int": st.sampled_from(INTS),
    "int64": st.sampled_from(INTS),
    "float": st.sampled_from(NUMBERS),
    "double": st.sampled_from(NUMBERS),
    "half": st.sampled_from([0.0, 1.0, -2.0]),
    "string": st.sampled_from(["", "444", "false", "1", "nan", "(1, 1, 1)"]),
    "token": st.sampled_from(["", "false", "true", "auto"]),
    "int3": st.tuples(*[st.sampled_from(INTS)] * 3).map(lambda v: Gf.Vec3i(*v)),
    "float3": st.tuples(*[st.sampled_from(NUMBERS)] * 3).map(lambda v: Gf.Vec3f(*v)),
    "double3": st.tuples(*[st.sampled_from(NUMBERS)] * 3).map(lambda v: Gf.Vec3d(*v)),
    "color3f": st.tuples(*[st.sampled_from(NUMBERS)] * 3).map(lambda v: Gf.Vec3f(*v)),
    "int2": st.tuples(*[st.sampled_from(INTS)] * 2).map(lambda v: Gf.Vec2i(*v)),
    "float[]": st.lists(st.sampled_from(NUMBERS), max_size=3),
    "int[]": st.lists(st.sampled_from(INTS), max_size=3),
    "asset": st.sampled_from(["", "./x.exr", "@"]).map(Sdf.AssetPath),
    "matrix4d": st.just(Gf.Matrix4d(1.0)),
}
VOLUME_ATTRS = [
    "lightVolume:resolution",
    "lightVolume:adaptiveResolution",
    "lightVolume:voxelsPerMeter",
    "lightVolume:bake",
]
LIGHT_ATTRS = [
    "inputs:intensity",
    "inputs:exposure",
    "inputs:color",
    "inputs:diffuse",
    "inputs:normalize",
    "inputs:radius",
    "inputs:width",
    "inputs:height",
    "inputs:angle",
    "treatAsPoint",
    "inputs:enableColorTemperature",
    "inputs:colorTemperature",
    "inputs:shaping:cone:angle",
    "pointLightVolume:range",
    "pointLightVolume:brightnessCutoff",
]
_DATA = Path(tempfile.mkdtemp(prefix="usdlightvol-fuzz-"))  # data files of the fuzzed bakes
atexit.register(shutil.rmtree, _DATA, True)


def _typed_stage(edits) -> Usd.Stage:
    """A 1 m volume at 1 voxel and one light, with `edits` [(prim, attr, type, value)] authored
    with the Sdf API (so any type can be authored over the schema's declared one)."""
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    vol = Sdf.PrimSpec(layer, "Vol", Sdf.SpecifierDef, "Xform")
    vol.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=["LightVolumeAPI"]))
    Sdf.AttributeSpec(vol, "lightVolume:adaptiveResolution", Sdf.ValueTypeNames.Bool).default = False
    Sdf.AttributeSpec(vol, "lightVolume:resolution", Sdf.ValueTypeNames.Int3).default = Gf.Vec3i(1, 1, 1)
    for prim_name, kind, api in (
        ("Lamp", "SphereLight", None),
        ("Packed", "SphereLight", "PointLightVolumeAPI"),
        ("Panel", "RectLight", None),
        ("Sun", "DistantLight", None),
    ):
        spec = Sdf.PrimSpec(layer, prim_name, Sdf.SpecifierDef, kind)
        if api:
            spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=[api]))
    for prim_name, attr, type_name, value in edits:
        spec = layer.GetPrimAtPath("/" + prim_name)
        old = spec.attributes.get(attr)
        if old is not None:
            spec.RemoveProperty(old)
        Sdf.AttributeSpec(spec, attr, Sdf.ValueTypeNames.Find(type_name)).default = value
    return Usd.Stage.Open(layer)


def _one_line(e: BaseException, *starts: str) -> str:
    msg = str(e)
    assert msg and "\n" not in msg and msg.startswith(starts), msg
    return msg


from usdlightvol.usd.inputs import LIGHT_INPUTS, POINT_LIGHT_INPUTS, VOLUME_INPUTS  # noqa: E402

DECLARED = {
    name: decl for table in (VOLUME_INPUTS, LIGHT_INPUTS, POINT_LIGHT_INPUTS) for name, (_, decl) in table.items()
}


def _type_for(attr: str):
    """Half the time the schema's declared type (values then test ranges), else any type."""
    return st.one_of(st.just(DECLARED[attr]), st.sampled_from(sorted(TYPED_VALUES)))


edit = (
    st.one_of(
        st.tuples(st.just("Vol"), st.sampled_from(VOLUME_ATTRS)),
        st.tuples(st.sampled_from(["Lamp", "Packed", "Panel", "Sun"]), st.sampled_from(LIGHT_ATTRS)),
    )
    .flatmap(lambda t: _type_for(t[1]).map(lambda ty: (t[0], t[1], ty)))
    .flatmap(lambda t: TYPED_VALUES[t[2]].map(lambda v: (t[0], t[1], t[2], v)))
)


def attribute_types_case(edits, bake: bool) -> None:
    stage = _typed_stage(edits)
    try:
        check_stage(stage)
        if bake:
            result = usdlightvol.bake(stage, samples=1, data_dir=str(_DATA), probes=False)
            assert all(np.all(np.isfinite(v.mean_L0)) for v in result.volumes)
        else:
            read_scene(stage)
    except BakeError as e:
        msg = _one_line(e, "/Vol: ", "/Lamp: ", "/Packed: ", "/Panel: ", "/Sun: ", "anon:")
        event("attribute types: BakeError " + ("type" if "authored as" in msg else "value"))
        return
    event("attribute types: " + ("baked" if bake else "read"))


@FUZZ
@given(edits=st.lists(edit, min_size=1, max_size=3))
def test_fuzz_schema_typed_inputs(edits):
    attribute_types_case(edits, bake=True)


ARG_VALUES = [
    "0",
    "1",
    "-1",
    "8",
    "9",
    "2.5",
    "1e-3",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "abc",
    "",
    " 3 ",
    "0x10",
    "1048576",
    "1048577",
    "1024",
    "1025",
    "99999999999999999999999",
    "-0",
]
ARG_OPTIONS = ["--samples", "--seed", "--threads", "--time", "--target-error", "--time-budget", "--max-samples"]


def cli_arguments_case(pairs, flags) -> None:
    argv = ["bake", "s.usda"] + [x for p in pairs for x in p] + list(flags)
    try:
        args = cli._parser().parse_args(argv)
    except cli._UsageError as e:
        msg = _one_line(e, "usdlightvol bake: ")
        assert "argument --" in msg or "expected one argument" in msg, msg
        event("CLI arguments: usage error (exit 2)")
        return
    check_options(options.from_cli(args))  # whatever the CLI accepts, the API accepts (one option table)
    event("CLI arguments: accepted")


@FUZZ
@given(
    pairs=st.lists(st.tuples(st.sampled_from(ARG_OPTIONS), st.sampled_from(ARG_VALUES)), max_size=4),
    flags=st.lists(st.sampled_from(["--json", "-q", "--dering", "--no-probes"]), max_size=2, unique=True),
)
def test_fuzz_cli_arguments(pairs, flags):
    cli_arguments_case(pairs, flags)


_BAKED = {}


def _baked_stage() -> Usd.Stage:
    if "stage" not in _BAKED:
        st_ = new_stage()
        volume(st_, "/V", size=(2, 2, 2), resolution=(2, 2, 2))
        UsdLux.SphereLight.Define(st_, "/L").CreateIntensityAttr(10.0)
        usdlightvol.bake(st_, samples=8, data_dir=str(_DATA))
        _BAKED["stage"] = st_
    return _BAKED["stage"]


array_like = st.one_of(
    st.integers(0, 5).flatmap(lambda n: st.lists(st.tuples(wild, wild, wild), min_size=n, max_size=n)),
    st.tuples(st.integers(0, 4), st.integers(0, 4)).flatmap(
        lambda s: st.lists(st.lists(wild, min_size=s[1], max_size=s[1]), min_size=s[0], max_size=s[0])
    ),
    st.lists(wild, max_size=4),
    st.sampled_from(["abc", None, 3.0, [[1, 2], [3]], [["a", "b", "c"]], {"x": 1}, [[True, False, True]]]),
)


def evaluate_case(points, normals) -> None:
    try:
        out = usdlightvol.evaluate(_baked_stage(), points, normals)
    except BakeError as e:
        msg = _one_line(e, "points", "normals")
        kind = (
            "shape"
            if "shape" in msg
            else "not finite"
            if "not finite" in msg
            else "zero normal"
            if "zero length" in msg
            else "not numbers"
            if "numbers" in msg
            else "other"
        )
        event(f"evaluate: BakeError {msg.split()[0].rstrip(':')} {kind}")
        return
    assert out.ndim == 2 and out.shape[1] == 3 and np.all(np.isfinite(out))
    assert out.shape[0] == len(np.asarray(points, np.float64))
    event("evaluate: values")


# well-formed (N, 3) points with per-point or one broadcast normal (values must come out finite)
matched = st.integers(0, 6).flatmap(
    lambda n: st.tuples(
        st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n),
        st.one_of(
            st.lists(st.tuples(finite, finite, finite), min_size=n, max_size=n), st.tuples(finite, finite, finite)
        ),
    )
)
evaluate_inputs = st.one_of(st.tuples(array_like, array_like), matched)


@FUZZ
@given(case=evaluate_inputs)
def test_fuzz_evaluate_inputs(case):
    evaluate_case(*case)


@pytest.mark.slow
def test_fuzz_at_scale():
    """10,000 generated cases: 4,000 attribute-type stages (each baked at 1 voxel and 1 sample
    when valid), 3,000 CLI argument lists and 3,000 evaluate inputs."""
    counts = {}
    OUTCOMES.clear()
    for name, n, prop in (
        (
            "attribute types",
            4000,
            given(edits=st.lists(edit, min_size=1, max_size=3))(lambda edits: attribute_types_case(edits, bake=True)),
        ),
        (
            "CLI arguments",
            3000,
            given(
                pairs=st.lists(st.tuples(st.sampled_from(ARG_OPTIONS), st.sampled_from(ARG_VALUES)), max_size=4),
                flags=st.lists(st.sampled_from(["--json", "-q", "--dering"]), max_size=2, unique=True),
            )(cli_arguments_case),
        ),
        ("evaluate inputs", 3000, given(case=evaluate_inputs)(lambda case: evaluate_case(*case))),
    ):
        calls = [0]
        inner = prop.hypothesis.inner_test

        def counted(*a, _inner=inner, calls=calls, **k):
            calls[0] += 1
            return _inner(*a, **k)

        prop.hypothesis.inner_test = counted
        settings(
            max_examples=n, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True, database=None
        )(prop)()
        counts[name] = calls[0]
    total = sum(counts.values())
    print("fuzz cases run:", json.dumps(counts), "total", total)
    print("outcomes:", json.dumps(dict(sorted(OUTCOMES.items())), indent=1))
    assert total >= 10_000, counts
