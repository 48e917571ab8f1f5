"""Houdini (Solaris) glue: a Python LOP body and a shelf tool.

Python LOP (bakes the stage flowing through it, in memory; results go into the LOP's layer):

    from usdlightvol.dcc import houdini
    houdini.python_lop(hou.pwd())

Shelf tool (bakes the selected LOP's composed stage into a new layer on disk to sublayer):

    from usdlightvol.dcc import houdini
    houdini.shelf_bake()

Data files go to $HIP/lightvolumes (created) unless data_dir= says otherwise.  Needs
usdlightvol installed into Houdini's Python without usd-core (Houdini brings its own pxr).
Every call into Houdini goes through the `hou` module (imported where it is used: only inside
Houdini), type-checked against types-houdini's stubs (`./dev check`); the tests replace `hou`
in sys.modules, its documented boundary.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from usdlightvol.errors import BakeError

from .commands import bake_stage

if TYPE_CHECKING:
    import hou as _hou

    from usdlightvol.pipeline.results import BakeResult


def _hip_folder() -> str:
    """$HIP/lightvolumes, created."""
    import hou

    folder = Path(hou.expandString("$HIP")) / "lightvolumes"
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder)


def python_lop(node: _hou.LopNode, data_dir: str | None = None, **options: Any) -> BakeResult:
    """The body of a Python LOP: bake node.editableStage() in memory (its layer gets the
    results); returns the BakeResult."""
    stage = node.editableStage()
    if stage is None:
        raise BakeError(f"{node.path()}: no editable stage (call python_lop from the node's own Python LOP body)")
    return bake_stage(stage, data_dir=data_dir or _hip_folder(), log=print, **options)


def shelf_bake(node: _hou.LopNode | None = None, output: str | None = None, **options: Any) -> BakeResult:
    """Bake the composed stage of `node` (default: the selected LOP) into `output`
    (default $HIP/lightvolumes/<node name>.usda), a new layer holding the stage and the bake."""
    import hou

    from usdlightvol.pipeline.bake import bake

    if node is None:
        picked = [n for n in hou.selectedNodes() if isinstance(n, hou.LopNode)]
        if len(picked) != 1:
            raise BakeError("select one LOP node to bake its stage")
        node = picked[0]
    stage = node.stage()
    if stage is None:
        raise BakeError(f"{node.path()}: the node has no stage (does it cook?)")
    folder = _hip_folder()
    out = output or str(Path(folder) / f"{node.name()}.usda")
    result = bake(stage, output=out, data_dir=folder, **options)
    print(f"usdlightvol: baked {sum(v.baked for v in result.volumes)} light volumes into {result.layer}")
    return result
