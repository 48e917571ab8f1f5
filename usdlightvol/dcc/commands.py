"""Host-independent command functions the DCC plug-ins call (no Qt, no host modules).

Each takes the host's live Usd.Stage and bakes it in memory through usdlightvol.bake: results
are authored into the stage's current edit target (the host saves it), the VDB and atlas
files go beside that layer, or into `data_dir` when the layer is not on disk (anonymous
session or LOP layers), by default <tmp>/usdlightvol/<stage name>.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pxr import Usd

from usdlightvol.errors import BakeError
from usdlightvol.pipeline.bake import BakeResult, ProgressCallback, bake

Log = Callable[[str], None]


def default_data_dir(stage: Usd.Stage) -> str:
    """Where a live bake's data files go: beside the edit target layer when it is a file,
    else <tmp>/usdlightvol/<root layer name> (created)."""
    target = stage.GetEditTarget().GetLayer()
    if target.realPath:
        return str(Path(target.realPath).resolve().parent)
    name = Path(stage.GetRootLayer().realPath or "").stem or "stage"
    folder = Path(tempfile.gettempdir()) / "usdlightvol" / name
    folder.mkdir(parents=True, exist_ok=True)
    return str(folder)


def summary_lines(result: BakeResult) -> list[str]:
    """One line per volume (baked or kept, and why) and a total line, for a host's log."""
    lines = [
        f"{v.path}: {'baked' if v.baked else 'kept'} ({v.reason}), {'x'.join(map(str, v.resolution))}, "
        f"{v.seconds:.2f} s"
        for v in result.volumes
    ]
    baked = sum(1 for v in result.volumes if v.baked)
    lines.append(
        f"{baked} of {len(result.volumes)} light volumes baked in {result.seconds:.2f} s; atlas {result.atlas_file}"
    )
    lines.extend(f"warning: {w}" for w in result.warnings)
    return lines


def bake_stage(
    stage: Usd.Stage,
    *,
    data_dir: str | os.PathLike[str] | None = None,
    log: Log | None = None,
    progress: ProgressCallback | None = None,
    cancel: threading.Event | None = None,
    **options: Any,
) -> BakeResult:
    """Bake a host's live stage in memory (see the module doc); options are BakeOptions fields
    (samples=, force=, scheduler=, ...).  Lines of the summary go to log (default: none)."""
    if not isinstance(stage, Usd.Stage):
        raise BakeError(f"the host gave no USD stage to bake (got {type(stage).__name__})")
    folder = os.fspath(data_dir) if data_dir is not None else default_data_dir(stage)
    result = bake(stage, data_dir=folder, progress=progress, cancel=cancel, **options)
    if log is not None:
        for line in summary_lines(result):
            log(line)
    return result
