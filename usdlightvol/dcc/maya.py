"""Maya (mayaUsd) glue: bake the stage of a mayaUsdProxyShape in memory.

    from usdlightvol.dcc import maya
    maya.bake_proxy()                       # the scene's only proxy shape
    maya.bake_proxy("|stage1|stageShape1")  # a given one

Results are authored into the proxy stage's current edit target (save it with the Maya
scene or Layer Editor); data files go beside that layer, or into data_dir= (default
<tmp>/usdlightvol/<name>) when it is anonymous.  Needs usdlightvol installed into mayapy
without usd-core (mayaUsd brings its own pxr).  Calls into Maya go through `maya.cmds`
(type-checked against maya-stubs, `./dev check`) and `mayaUsd.ufe` (no stubs exist), imported
where used: the tests replace both in sys.modules, their documented boundary.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from usdlightvol.errors import BakeError

from .commands import bake_stage

if TYPE_CHECKING:
    from pxr import Usd

    from usdlightvol.pipeline.results import BakeResult


def proxy_stage(shape: str | None = None) -> Usd.Stage:
    """The Usd.Stage of a proxy shape (default: the only one in the scene)."""
    import maya.cmds as cmds
    import mayaUsd.ufe

    if shape is None:
        shapes = cmds.ls(type="mayaUsdProxyShape", long=True) or []
        if len(shapes) != 1:
            raise BakeError(f"found {len(shapes)} mayaUsdProxyShape nodes; name the one to bake")
        shape = shapes[0]
    stage = mayaUsd.ufe.getStage(shape)
    if stage is None:
        raise BakeError(f"{shape}: no USD stage on this proxy shape")
    return stage


def bake_proxy(shape: str | None = None, data_dir: str | None = None, **options: Any) -> BakeResult:
    """Bake every light volume of the proxy shape's stage; returns the BakeResult."""
    return bake_stage(proxy_stage(shape), data_dir=data_dir, log=print, **options)
