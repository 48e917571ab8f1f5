"""DCC plug-ins: their command functions bake an in-memory stage (no Qt, no host modules)."""

import json
import sys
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


def _fake_hou(tmp_path, selected):
    """The `hou` module at its boundary (sys.modules): expandString, selectedNodes, LopNode."""

    class LopNode:  # what Houdini's LOP nodes are; their methods as types-houdini declares them
        def __init__(self, name, stage=None, editable=None):
            self._name, self._stage, self._editable = name, stage, editable

        def stage(self):
            return self._stage

        def editableStage(self):
            return self._editable

        def name(self):
            return self._name

        def path(self):
            return f"/stage/{self._name}"

    hou = types.ModuleType("hou")
    hou.LopNode = LopNode
    hou.expandString = lambda s: s.replace("$HIP", str(tmp_path))
    hou.selectedNodes = lambda: list(selected)
    return hou


def test_houdini_python_lop_and_shelf(tmp_path, monkeypatch):
    """A Python LOP's body bakes its editable stage in memory (the LOP's layer holds the
    results, data in $HIP/lightvolumes); the shelf tool bakes the selected LOP's stage into
    $HIP/lightvolumes/<node>.usda; a selection that is not one LOP is a one-line error."""
    selected: list = []
    hou = _fake_hou(tmp_path, selected)
    monkeypatch.setitem(sys.modules, "hou", hou)
    st = _memory_stage()
    r = houdini.python_lop(hou.LopNode("python1", editable=st), samples=16)
    _baked_here(st, r, tmp_path / "lightvolumes")
    with pytest.raises(BakeError, match="/stage/python2: no editable stage"):
        houdini.python_lop(hou.LopNode("python2"), samples=16)
    selected += [hou.LopNode("lights1", stage=_memory_stage()), object()]  # a LOP and an OBJ node
    r2 = houdini.shelf_bake(samples=16)
    out = tmp_path / "lightvolumes" / "lights1.usda"
    assert r2.layer == str(out.resolve()) and out.is_file()
    baked = Usd.Stage.Open(str(out))
    assert baked.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath
    selected.clear()
    with pytest.raises(BakeError, match="select one LOP"):
        houdini.shelf_bake()
    with pytest.raises(BakeError, match="/stage/empty: the node has no stage"):
        houdini.shelf_bake(hou.LopNode("empty"))


def test_maya_proxy_shape(tmp_path, monkeypatch):
    """The only mayaUsdProxyShape's stage (maya.cmds.ls, mayaUsd.ufe.getStage) bakes in memory
    into its edit target; two shapes or none are a one-line error naming the count."""
    st = _memory_stage()
    shapes = ["|stage1|stageShape1"]
    cmds = types.ModuleType("maya.cmds")
    cmds.ls = lambda type, long: list(shapes) if type == "mayaUsdProxyShape" and long else []
    maya_pkg = types.ModuleType("maya")
    maya_pkg.cmds = cmds
    ufe = types.ModuleType("mayaUsd.ufe")
    ufe.getStage = lambda shape: st if shape == "|stage1|stageShape1" else None
    maya_usd = types.ModuleType("mayaUsd")
    maya_usd.ufe = ufe
    for name, mod in (("maya", maya_pkg), ("maya.cmds", cmds), ("mayaUsd", maya_usd), ("mayaUsd.ufe", ufe)):
        monkeypatch.setitem(sys.modules, name, mod)
    r = maya.bake_proxy(data_dir=str(tmp_path), samples=16)
    _baked_here(st, r, tmp_path)
    shapes.append("|b|s")
    with pytest.raises(BakeError, match="found 2 mayaUsdProxyShape"):
        maya.bake_proxy()
    with pytest.raises(BakeError, match=r"\|b\|s: no USD stage"):
        maya.bake_proxy("|b|s")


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


def test_usdview_plugin_loads_as_usdviewq_loads_it(tmp_path, monkeypatch):
    """usdviewq's loadPlugins, step by step as OpenUSD's pxr/usdImaging/usdviewq/plugin.py does
    it (usd-core ships no usdviewq: its `plugin` module is replaced by one defining the same
    PluginContainer Tf type, the boundary): Plug finds the container type that plugInfo.json
    declares, derived from pxr.Usdviewq.plugin.PluginContainer; Load() imports the module;
    the type's pythonClass is instantiated; registerPlugins(registry, usdviewApi) registers
    commands by (name, displayName, callback[, description]); configureView(registry,
    uiBuilder) adds them to menus by findOrCreateMenu(name).addItem(command); running the
    command calls the callback with the usdviewApi, which bakes usdview's stage."""
    from pxr import Plug, Tf

    stub = types.ModuleType("pxr.Usdviewq.plugin")
    base = type("PluginContainer", (), {"__module__": "pxr.Usdviewq.plugin"})
    stub.PluginContainer = base
    base_type = Tf.Type.Define(base)
    package = types.ModuleType("pxr.Usdviewq")
    package.plugin = stub
    monkeypatch.setitem(sys.modules, "pxr.Usdviewq", package)
    monkeypatch.setitem(sys.modules, "pxr.Usdviewq.plugin", stub)
    monkeypatch.delitem(sys.modules, "usdlightvol.dcc.usdview", raising=False)
    Plug.Registry().RegisterPlugins(str(DCC / "usdview"))
    found = [t for t in Plug.Registry.GetAllDerivedTypes(base_type) if t.typeName.startswith("usdlightvol.")]
    assert [t.typeName for t in found] == ["usdlightvol.dcc.usdview.LightVolumePluginContainer"]
    plugin = Plug.Registry().GetPluginForType(found[0])
    plugin.Load()
    assert found[0].pythonClass is not None
    container = found[0].pythonClass()

    monkeypatch.setattr(commands.tempfile, "gettempdir", lambda: str(tmp_path))
    st = _memory_stage()
    shown: list[str] = []
    api = types.SimpleNamespace(stage=st, PrintStatus=shown.append)

    class Registry:  # usdviewq's PluginRegistry: registerCommandPlugin(name, displayName, callback, description="")
        def __init__(self):
            self.commands = {}

        def registerCommandPlugin(self, name, displayName, callback, description=""):
            assert name not in self.commands  # usdviewq raises DuplicateCommandPlugin
            self.commands[name] = types.SimpleNamespace(displayName=displayName, run=lambda: callback(api))
            return self.commands[name]

    menus: dict[str, list] = {}

    class UIBuilder:  # usdviewq's PluginUIBuilder / PluginMenu
        def findOrCreateMenu(self, menuName):
            return types.SimpleNamespace(
                addItem=lambda command, shortcut=None: menus.setdefault(menuName, []).append(command)
            )

    registry = Registry()
    container.registerPlugins(registry, api)
    container.configureView(registry, UIBuilder())
    ((menu, items),) = menus.items()
    assert menu == "Light volumes" and [c.displayName for c in items] == ["Bake light volumes"]
    items[0].run()
    assert shown and shown[-1].startswith("usdlightvol: 1 of 1 light volumes baked")
    assert st.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath


def test_kit_extension_runs_with_kit_modules_at_their_boundary(tmp_path, monkeypatch):
    """The Kit extension module loaded with omni.ext, omni.usd and omni.kit.menu.utils
    replaced in sys.modules (the Kit kernel cannot be installed here: docs/dcc_kit.md):
    on_startup adds "Light Volumes > Bake light volumes", clicking it bakes the stage
    omni.usd's context gives (a live Usd.Stage, in memory), on_shutdown removes the item."""
    import importlib.util

    st = _memory_stage()
    menus: dict[str, list] = {}
    ext = types.ModuleType("omni.ext")
    ext.IExt = type("IExt", (), {})
    usd = types.ModuleType("omni.usd")
    usd.get_context = lambda: types.SimpleNamespace(get_stage=lambda: st)
    utils = types.ModuleType("omni.kit.menu.utils")
    utils.MenuItemDescription = lambda name, onclick_fn: types.SimpleNamespace(name=name, onclick_fn=onclick_fn)
    utils.add_menu_items = lambda items, menu: menus.setdefault(menu, []).extend(items)
    utils.remove_menu_items = lambda items, menu: [menus[menu].remove(i) for i in items]
    omni = types.ModuleType("omni")
    omni.ext, omni.usd = ext, usd
    for name, mod in (
        ("omni", omni),
        ("omni.ext", ext),
        ("omni.usd", usd),
        ("omni.kit", types.ModuleType("omni.kit")),
        ("omni.kit.menu", types.ModuleType("omni.kit.menu")),
        ("omni.kit.menu.utils", utils),
    ):
        monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setattr(commands.tempfile, "gettempdir", lambda: str(tmp_path))
    path = DCC / "omniverse" / "usdlightvol.kit" / "usdlightvol_kit" / "extension.py"
    spec = importlib.util.spec_from_file_location("usdlightvol_kit_extension", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    extension = module.LightVolumeExtension()
    extension.on_startup("usdlightvol.kit-0.1.0")
    ((menu, items),) = menus.items()
    assert menu == "Light Volumes" and [i.name for i in items] == ["Bake light volumes"]
    items[0].onclick_fn()
    assert st.GetPrimAtPath("/World/Vol").GetAttribute(schema.VDB_FILE).Get().resolvedPath
    assert not st.GetRootLayer().realPath  # baked in memory
    extension.on_shutdown()
    assert menus["Light Volumes"] == []
