"""Schema-typed input checks: a wrong type or value is one BakeError naming the prim, the
attribute, the type found and the type expected; nothing is reinterpreted."""

import math

import pytest
from pxr import Usd

import usdlightvol
from usdlightvol import BakeError
from usdlightvol.usd.inputs import check_stage

HEADER = '#usda 1.0\n(\n    metersPerUnit = 1\n    upAxis = "Y"\n)\n'


def _volume(body: str) -> str:
    return HEADER + f'def Xform "Vol" (prepend apiSchemas = ["LightVolumeAPI"]) {{\n{body}\n}}\n'


def _light(kind: str, body: str, point_volume: bool = False) -> str:
    api = ' (prepend apiSchemas = ["PointLightVolumeAPI"])' if point_volume else ""
    return (
        _volume("    bool lightVolume:adaptiveResolution = 0\n    int3 lightVolume:resolution = (1, 1, 1)")
        + f'def {kind} "Lamp"{api} {{\n{body}\n}}\n'
    )


def _stage(tmp_path, text: str, name: str = "s.usda"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "line, found, expected",
    [
        ('string lightVolume:resolution = "444"', "string", "int3"),
        ("int lightVolume:resolution = 4", "int", "int3"),
        ("float3 lightVolume:resolution = (4.5, 4, 4)", "float3", "int3"),
        ('string lightVolume:adaptiveResolution = "false"', "string", "bool"),
        ("int lightVolume:adaptiveResolution = 0", "int", "bool"),
        ('string lightVolume:voxelsPerMeter = "3"', "string", "float"),
        ("int lightVolume:voxelsPerMeter = 3", "int", "float"),
        ("float3 lightVolume:voxelsPerMeter = (3, 3, 3)", "float3", "float"),
        ("int lightVolume:bake = 0", "int", "bool"),
        ('token lightVolume:bake = "false"', "token", "bool"),
    ],
)
def test_wrong_volume_input_type_is_one_error_naming_everything(tmp_path, line, found, expected):
    src = _stage(tmp_path, _volume("    " + line))
    before = src.read_bytes()
    with pytest.raises(BakeError) as e:
        usdlightvol.bake(str(src), samples=1)
    msg = str(e.value)
    attr = line.split()[1]
    assert "\n" not in msg
    assert msg.startswith("/Vol: ") and attr in msg and f"authored as {found}" in msg and f"declares {expected}" in msg
    assert src.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["s.usda"]


@pytest.mark.parametrize(
    "line, needle",
    [
        ("int3 lightVolume:resolution = (0, 2, 2)", "three integers >= 1"),
        ("int3 lightVolume:resolution = (2, -1, 2)", "three integers >= 1"),
        ("float lightVolume:voxelsPerMeter = 0", "must be > 0"),
        ("float lightVolume:voxelsPerMeter = -2", "must be > 0"),
        ("float lightVolume:voxelsPerMeter = nan", "not finite"),
        ("float lightVolume:voxelsPerMeter = inf", "not finite"),
    ],
)
def test_out_of_range_volume_inputs(tmp_path, line, needle):
    with pytest.raises(BakeError, match=needle) as e:
        usdlightvol.bake(str(_stage(tmp_path, _volume("    " + line))), samples=1)
    assert str(e.value).startswith("/Vol: ")


def test_declared_types_and_other_float_precisions_are_accepted(tmp_path):
    ok = _volume(
        "    bool lightVolume:adaptiveResolution = 1\n    double lightVolume:voxelsPerMeter = 2\n"
        "    bool lightVolume:bake = 1\n    int3 lightVolume:resolution = (2, 2, 2)"
    )
    stage = Usd.Stage.Open(str(_stage(tmp_path, ok)))
    check_stage(stage)  # no error
    result = usdlightvol.bake(stage, samples=1, data_dir=str(tmp_path))
    assert result.volumes[0].resolution == (2, 2, 2)  # unit cube at 2 voxels per metre


@pytest.mark.parametrize(
    "kind, line, needle",
    [
        (
            "SphereLight",
            'string inputs:intensity = "x"',
            "inputs:intensity is authored as string; the schema declares float",
        ),
        ("SphereLight", "int inputs:exposure = 2", "inputs:exposure is authored as int; the schema declares float"),
        ("SphereLight", "float inputs:color = 1", "inputs:color is authored as float; the schema declares color3f"),
        ("RectLight", 'string inputs:width = "1"', "inputs:width is authored as string"),
        ("SphereLight", "int inputs:normalize = 1", "inputs:normalize is authored as int; the schema declares bool"),
        ("SphereLight", "float inputs:intensity = -5", "inputs:intensity is negative"),
        ("DistantLight", "float inputs:intensity = -1", "inputs:intensity is negative"),
        ("SphereLight", "color3f inputs:color = (1, -0.5, 1)", "inputs:color has a negative component"),
        ("SphereLight", "float inputs:intensity = nan", "inputs:intensity is not finite"),
        ("SphereLight", "float inputs:intensity = inf", "inputs:intensity is not finite"),
        ("SphereLight", "float inputs:exposure = 5000", "emission"),
        ("SphereLight", "float inputs:radius = nan", "inputs:radius is not finite"),
        ("DomeLight", "color3f inputs:color = (nan, 1, 1)", "inputs:color is not finite"),
    ],
)
def test_bad_light_inputs_name_the_light(tmp_path, kind, line, needle):
    src = _stage(tmp_path, _light(kind, "    " + line))
    with pytest.raises(BakeError, match=needle.replace("(", r"\(").replace(")", r"\)")) as e:
        usdlightvol.bake(str(src), samples=1)
    assert str(e.value).startswith("/Lamp: ") and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "line, needle",
    [
        (
            'string pointLightVolume:range = "3"',
            "pointLightVolume:range is authored as string; the schema declares float",
        ),
        ("int pointLightVolume:brightnessCutoff = 1", "pointLightVolume:brightnessCutoff is authored as int"),
        ("float pointLightVolume:range = -1", "pointLightVolume:range must be >= 0"),
        ("float pointLightVolume:range = nan", "pointLightVolume:range is not finite"),
        ("float pointLightVolume:range = 1e30", "pointLightVolume:range must be <= 1e"),
        ("float inputs:intensity = -2", "inputs:intensity is negative"),
    ],
)
def test_point_light_volume_inputs(tmp_path, line, needle):
    src = _stage(tmp_path, _light("SphereLight", "    " + line, point_volume=True))
    with pytest.raises(BakeError, match=needle) as e:
        usdlightvol.bake(str(src), samples=1)
    assert str(e.value).startswith("/Lamp: ")


def test_a_zero_light_is_fine_and_bakes_to_zero(tmp_path):
    src = _stage(tmp_path, _light("SphereLight", "    float inputs:intensity = 0"))
    result = usdlightvol.bake(str(src), samples=1)
    assert result.volumes[0].mean_L0 == [0.0, 0.0, 0.0]
    assert any("no lights" in w for w in result.warnings)


def test_checks_read_the_time_code_baked(tmp_path):
    body = "    float inputs:intensity.timeSamples = {\n        1: 1,\n        2: -1,\n    }"
    stage = Usd.Stage.Open(str(_stage(tmp_path, _light("SphereLight", body))))
    check_stage(stage, Usd.TimeCode(1))
    with pytest.raises(BakeError, match="negative"):
        check_stage(stage, Usd.TimeCode(2))
    assert math.isclose(stage.GetPrimAtPath("/Lamp").GetAttribute("inputs:intensity").Get(2), -1)


def test_invisible_lights_are_not_checked(tmp_path):
    body = '    float inputs:intensity = -5\n    token visibility = "invisible"'
    result = usdlightvol.bake(str(_stage(tmp_path, _light("SphereLight", body))), samples=1)
    assert result.lights == 0


def test_data_dir_for_a_path_bake(tmp_path):
    src = _stage(tmp_path, _light("SphereLight", "    float inputs:intensity = 1"))
    (tmp_path / "cache").mkdir()
    usdlightvol.bake(str(src), samples=1, data_dir=str(tmp_path / "cache"))
    stage = Usd.Stage.Open(str(src))
    asset = stage.GetPrimAtPath("/Vol").GetAttribute("lightVolume:vdb:file").Get()
    assert asset.path == "./cache/s.Vol.vdb" and asset.resolvedPath
    with pytest.raises(BakeError, match="nowhere: data folder does not exist"):
        usdlightvol.bake(str(src), samples=1, data_dir=str(tmp_path / "nowhere"))
