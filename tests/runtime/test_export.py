"""`usdlightvol export-runtime`: the engine-side JSON, its JSON Schema, and the round trip."""

from __future__ import annotations

import copy
import dataclasses
import json

import jsonschema
import numpy as np
import pytest

import usdlightvol
from tests.support.runtime_scenes import baked_overlap, baked_shadowed_rooms, room_points, two_room_points
from usdlightvol import cli
from usdlightvol.runtime import export as runtime


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    stage = baked_overlap(tmp_path_factory.mktemp("overlap"))
    out = stage.parent / "export" / "runtime.json"
    out.parent.mkdir()
    assert cli.main(["export-runtime", str(stage), "-o", str(out)]) == 0
    return stage, out


def test_export_follows_its_schema(exported):
    _, out = exported
    data = json.loads(out.read_text())
    schema = json.loads(runtime.SCHEMA_FILE.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(data, schema)
    assert [v["additive"] for v in data["volumes"]] == [True, False, False, False]  # shader order
    assert [v["path"] for v in data["volumes"][1:]] == ["/Overlap/Crate/Volume", "/Overlap/Detail", "/Overlap/Room"]
    assert data["additiveCount"] == 1 and len(data["pointLights"]) == 2
    assert (out.parent / data["atlas"]["file"]).is_file()
    bad = copy.deepcopy(data)
    bad["volumes"][0]["rotation"] = bad["volumes"][0]["rotation"][:8]
    with pytest.raises(usdlightvol.BakeError, match="volumes/0/rotation"):
        runtime.validate(bad)


@pytest.mark.parametrize("mode", ["linear", "geomerics", "zh3"])
def test_export_round_trips_into_the_same_evaluate(exported, mode):
    stage, out = exported
    pts, n = room_points(3000, seed=2)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    got = runtime.load(out).evaluate(pts, n, mode)
    assert np.abs(want).max() > 0
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_moved_crate_is_exported_with_its_current_transform(exported):
    _, out = exported
    data = json.loads(out.read_text())
    crate = next(v for v in data["volumes"] if v["path"] == "/Overlap/Crate/Volume")
    rot = np.array(crate["rotation"]).reshape(3, 3)
    a = np.radians(35.0)
    assert np.allclose(rot, [[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]], atol=1e-6)
    w2l = np.array(crate["worldToLocal"]).reshape(4, 4)
    centre = np.array([1.4, 0.6, 0.7, 1.0]) @ w2l  # the moved volume's centre -> local 0
    assert np.allclose(centre[:3], 0.0, atol=1e-9)


def test_export_errors(tmp_path, exported, capsys):
    stage, _ = exported
    assert cli.main(["export-runtime", str(stage), "-o", str(tmp_path / "r.txt")]) == 1
    assert "must be named .json" in capsys.readouterr().err
    assert cli.main(["export-runtime", str(stage), "-o", str(tmp_path / "none" / "r.json"), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["exit_code"] == 1
    (tmp_path / "x.json").write_text("{}")
    with pytest.raises(usdlightvol.BakeError, match="not a usdlightvol runtime export"):
        runtime.load(tmp_path / "x.json")


@pytest.fixture(scope="module")
def exported_shadows(tmp_path_factory):
    stage = baked_shadowed_rooms(tmp_path_factory.mktemp("tworooms"))
    out = stage.parent / "runtime.json"
    assert cli.main(["export-runtime", str(stage), "-o", str(out)]) == 0
    return stage, out


def test_export_carries_the_shadow_masks(exported_shadows):
    from pxr import Usd

    from usdlightvol.runtime import pointlights
    from usdlightvol.store import shadowatlas

    stage, out = exported_shadows
    data = json.loads(out.read_text())
    runtime.validate(data)
    st = Usd.Stage.Open(str(stage))
    for v in data["volumes"]:
        uvw = shadowatlas.uvw(st.GetPrimAtPath(v["path"]))
        assert uvw is not None  # the lamp reaches all three volumes
        assert np.allclose(v["shadowUvwMin"], uvw[0]) and np.allclose(v["shadowUvwScale"], uvw[1])
    lamp = next(lt for lt in data["pointLights"] if lt["path"] == "/TwoRooms/Lights/Lamp")
    assert lamp["shadowSlot"] == st.GetPrimAtPath(lamp["path"]).GetAttribute(pointlights.ATTR_SHADOW_SLOT).Get() == 0
    bad = copy.deepcopy(data)
    bad["pointLights"][0]["shadowSlot"] = 4
    with pytest.raises(usdlightvol.BakeError, match="pointLights/0/shadowSlot"):
        runtime.validate(bad)
    none = copy.deepcopy(data)
    none["volumes"][0]["shadowUvwMin"] = none["volumes"][0]["shadowUvwScale"] = None
    runtime.validate(none)  # null: a volume without a mask


@pytest.mark.parametrize("mode", ["linear", "zh3"])
def test_export_with_shadows_round_trips_into_the_same_evaluate(exported_shadows, mode):
    stage, out = exported_shadows
    pts, n = two_room_points(4000, seed=3)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    rt = runtime.load(out)
    got = rt.evaluate(pts, n, mode)
    assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
    for v in rt.volumes:  # unshadowed, the loaded runtime is far off
        v.shadow_uvw = None
    rt.lights = [dataclasses.replace(lt, shadow_slot=-1) for lt in rt.lights]
    off = rt.evaluate(pts, n, mode)
    assert (np.abs(off - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-6)).max() > 0.1


def test_a_version_1_export_loads_unshadowed(exported_shadows):
    """An export written before the shadow fields (format version 1) still loads: no masks, no
    slots, so it evaluates as the stage would with every light unshadowed."""
    stage, out = exported_shadows
    data = json.loads(out.read_text())
    data["version"] = 1
    for v in data["volumes"]:
        del v["shadowUvwMin"], v["shadowUvwScale"]
    for lt in data["pointLights"]:
        del lt["shadowSlot"]
    old = out.parent / "runtime_v1.json"
    old.write_text(json.dumps(data))
    rt = runtime.load(old)
    assert all(v.shadow_uvw is None for v in rt.volumes) and all(lt.shadow_slot == -1 for lt in rt.lights)
    pts, n = two_room_points(500, seed=4)
    want = runtime.load(out)
    for v in want.volumes:
        v.shadow_uvw = None
    assert np.allclose(rt.evaluate(pts, n), want.evaluate(pts, n), rtol=1e-12, atol=0)
