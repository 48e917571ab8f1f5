"""DCC plug-ins: their command functions bake an in-memory stage (no Qt, no host modules)."""

import json
import tomllib
import types
from pathlib import Path

import pytest
from pxr import Usd, UsdGeom, UsdLux

from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import BakeError
from usdlightvol.dcc import commands, houdini, kit_command, maya, usdview_command
from usdlightvol.usd import schema

ROOT = Path(__file__).resolve().parents[2]
DCC = ROOT / "usdlightvol" / "dcc"


def _memory_stage():
    st = new_stage()  # Usd.Stage.CreateInMemory: no file anywhere
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.5, 0.5, 0.5)))
    lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate((0, 1.0, 0))
    lamp.CreateRadiusAttr(0.2)
    lamp.CreateIntensityAttr(10.0)
    volume(st, "/World/Vol", size=(3, 3, 3), resolution=(3, 2, 2))
    return st


def _baked_here(st, result, folder: Path):
    prim = st.GetPrimAtPath("/World/Vol")
    asset = prim.GetAttribute(schema.VDB_FILE).Get()
    assert Path(asset.resolvedPath or asset.path).parent == folder.resolve()
    assert Path(result.atlas_file).is_file() and Path(result.atlas_file).parent == folder.resolve()
    assert result.volumes[0].baked and result.volumes[0].mean_L0[0] > 0
    assert not st.GetRootLayer().realPath  # still in memory, nothing saved


def test_bake_stage_in_memory(tmp_path):
    st = _memory_stage()
    lines = []
    r = commands.bake_stage(st, data_dir=tmp_path, samples=16, log=lines.append)
    _baked_here(st, r, tmp_path)
    assert lines[0].startswith("/World/Vol: baked (no earlier bake)") and "1 of 1 light volumes baked" in lines[1]
    again = commands.bake_stage(st, data_dir=tmp_path, samples=16)
    assert not again.volumes[0].baked and again.volumes[0].reason == "unchanged"
    with pytest.raises(BakeError, match="no USD stage"):
        commands.bake_stage(None)


def test_default_data_dir_for_an_anonymous_layer(tmp_path, monkeypatch):
    monkeypatch.setattr(commands.tempfile, "gettempdir", lambda: str(tmp_path))
    folder = commands.default_data_dir(_memory_stage())
    assert Path(folder) == tmp_path / "usdlightvol" / "stage" and Path(folder).is_dir()
    st = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    assert Path(commands.default_data_dir(st)) == tmp_path.resolve()


def test_usdview_command(tmp_path, monkeypatch):
    monkeypatch.setattr(commands.tempfile, "gettempdir", lambda: str(tmp_path))
    st = _memory_stage()
    shown = []
    api = types.SimpleNamespace(stage=st, PrintStatus=shown.append)
    r = usdview_command.bake_command(api, samples=16)
    _baked_here(st, r, tmp_path / "usdlightvol" / "stage")
    assert shown == [f"usdlightvol: 1 of 1 light volumes baked in {r.seconds:.1f} s"]
    empty = types.SimpleNamespace(stage=new_stage(), PrintStatus=shown.append)
    assert usdview_command.bake_command(empty) is None and "no prim has LightVolumeAPI" in shown[-1]


def test_usdview_plugin_files():
    info = json.loads((DCC / "usdview" / "plugInfo.json").read_text())
    plugin = info["Plugins"][0]
    assert plugin["Type"] == "python" and plugin["Name"] == "usdlightvol.dcc.usdview"
    ((type_name, spec),) = plugin["Info"]["Types"].items()
    assert type_name == plugin["Name"] + ".LightVolumePluginContainer"
    assert spec["bases"] == ["pxr.Usdviewq.plugin.PluginContainer"]
    text = (DCC / "usdview" / "__init__.py").read_text()
    assert "class LightVolumePluginContainer(PluginContainer)" in text and '"Bake light volumes"' in text


def test_houdini_python_lop_and_shelf(tmp_path):
    st = _memory_stage()
    node = types.SimpleNamespace(editableStage=lambda: st)
    hou = types.SimpleNamespace(expandString=lambda s: s.replace("$HIP", str(tmp_path)))
    r = houdini.python_lop(node, hou=hou, samples=16)
    _baked_here(st, r, tmp_path / "lightvolumes")
    lop = types.SimpleNamespace(stage=_memory_stage, name=lambda: "lights1", path=lambda: "/stage/lights1")
    hou.selectedNodes = lambda: [lop]
    r2 = houdini.shelf_bake(hou=hou, samples=16)
    out = tmp_path / "lightvolumes" / "lights1.usda"
    assert r2.layer == str(out.resolve()) and out.is_file()
    baked = Usd.Stage.Open(str(out))
    assert baked.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath
    hou.selectedNodes = lambda: []
    with pytest.raises(BakeError, match="select one LOP"):
        houdini.shelf_bake(hou=hou)


def test_maya_proxy_shape(tmp_path):
    st = _memory_stage()
    cmds = types.SimpleNamespace(ls=lambda type, long: ["|stage1|stageShape1"])
    ufe = types.SimpleNamespace(getStage=lambda shape: st if shape == "|stage1|stageShape1" else None)
    r = maya.bake_proxy(data_dir=str(tmp_path), cmds=cmds, ufe=ufe, samples=16)
    _baked_here(st, r, tmp_path)
    two = types.SimpleNamespace(ls=lambda type, long: ["|a|s", "|b|s"])
    with pytest.raises(BakeError, match="found 2 mayaUsdProxyShape"):
        maya.bake_proxy(cmds=two, ufe=ufe)


def test_omniverse_kit_command_and_extension(tmp_path):
    st = _memory_stage()
    lines = []
    r = kit_command.bake_current_stage(st, log=lines.append, data_dir=str(tmp_path), samples=16)
    _baked_here(st, r, tmp_path)
    assert (
        kit_command.bake_current_stage(None, log=lines.append) is None and lines[-1] == "usdlightvol: no stage is open"
    )
    ext = DCC / "omniverse" / "usdlightvol.kit"
    toml = tomllib.loads((ext / "config" / "extension.toml").read_text())
    assert toml["python"]["module"][0]["name"] == "usdlightvol_kit"
    assert toml["python"]["pipapi"]["requirements"] == ["usdlightvol"]
    assert (ext / "usdlightvol_kit" / "extension.py").is_file()


def test_usd_core_is_an_extra():
    """A host with its own pxr installs usdlightvol without usd-core."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.lower().startswith("usd-core") for d in project["dependencies"])
    assert any(d.startswith("usd-core") for d in project["optional-dependencies"]["usd"])
    assert any(d.startswith("dask[distributed]") for d in project["optional-dependencies"]["farm"])
