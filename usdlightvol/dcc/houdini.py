"""Houdini (Solaris) glue: a Python LOP body and a shelf tool.

Python LOP (bakes the stage flowing through it, in memory; results go into the LOP's layer):

    from usdlightvol.dcc import houdini
    houdini.python_lop(hou.pwd())

Shelf tool (bakes the selected LOP's composed stage into a new layer on disk to sublayer):

    from usdlightvol.dcc import houdini
    houdini.shelf_bake()

Data files go to $HIP/lightvolumes (created) unless data_dir= says otherwise.  Needs
usdlightvol installed into Houdini's Python without usd-core (Houdini brings its own pxr).
"""

from __future__ import annotations

import os
from pathlib import Path

from usdlightvol.errors import BakeError

from .commands import bake_stage


def _hip_folder(hou=None) -> str:
    hip = hou.expandString("$HIP") if hou is not None else os.environ.get("HIP", os.getcwd())
    folder = Path(hip) / "lightvolumes"
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder)


def python_lop(node, data_dir: str | None = None, hou=None, **options):
    """The body of a Python LOP: bake node.editableStage() in memory (its layer gets the
    results); returns the BakeResult."""
    stage = node.editableStage()
    return bake_stage(stage, data_dir=data_dir or _hip_folder(hou), log=print, **options)


def shelf_bake(node=None, output: str | None = None, hou=None, **options):
    """Bake the composed stage of `node` (default: the selected LOP) into `output`
    (default $HIP/lightvolumes/<node name>.usda), a new layer holding the stage and the bake."""
    from usdlightvol.pipeline.bake import bake

    if hou is None:
        import hou as houdini  # only inside Houdini

        hou = houdini
    if node is None:
        picked = [n for n in hou.selectedNodes() if hasattr(n, "stage")]
        if len(picked) != 1:
            raise BakeError("select one LOP node to bake its stage")
        node = picked[0]
    stage = node.stage()
    if stage is None:
        raise BakeError(f"{node.path()}: the node has no stage (does it cook?)")
    folder = _hip_folder(hou)
    out = output or str(Path(folder) / f"{node.name()}.usda")
    result = bake(stage, output=out, data_dir=folder, **options)
    print(f"usdlightvol: baked {sum(v.baked for v in result.volumes)} light volumes into {result.layer}")
    return result
