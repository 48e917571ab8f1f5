"""Maya (mayaUsd) glue: bake the stage of a mayaUsdProxyShape in memory.

    from usdlightvol.dcc import maya
    maya.bake_proxy()                       # the scene's only proxy shape
    maya.bake_proxy("|stage1|stageShape1")  # a given one

Results are authored into the proxy stage's current edit target (save it with the Maya
scene or Layer Editor); data files go beside that layer, or into data_dir= (default
<tmp>/usdlightvol/<name>) when it is anonymous.  Needs usdlightvol installed into mayapy
without usd-core (mayaUsd brings its own pxr).
"""

from __future__ import annotations

from usdlightvol.errors import BakeError

from .commands import bake_stage


def proxy_stage(shape: str | None = None, cmds=None, ufe=None):
    """The Usd.Stage of a proxy shape (default: the only one in the scene)."""
    if cmds is None:
        import maya.cmds as maya_cmds  # only inside Maya

        cmds = maya_cmds
    if ufe is None:
        import mayaUsd.ufe as maya_ufe

        ufe = maya_ufe
    if shape is None:
        shapes = cmds.ls(type="mayaUsdProxyShape", long=True) or []
        if len(shapes) != 1:
            raise BakeError(f"found {len(shapes)} mayaUsdProxyShape nodes; name the one to bake")
        shape = shapes[0]
    stage = ufe.getStage(shape)
    if stage is None:
        raise BakeError(f"{shape}: no USD stage on this proxy shape")
    return stage


def bake_proxy(shape: str | None = None, data_dir: str | None = None, cmds=None, ufe=None, **options):
    """Bake every light volume of the proxy shape's stage; returns the BakeResult."""
    return bake_stage(proxy_stage(shape, cmds, ufe), data_dir=data_dir, log=print, **options)
