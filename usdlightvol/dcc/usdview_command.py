"""The usdview command "Bake light volumes" (the plug-in in usdview/ registers it; no Qt here).

usdview's stage is the one it opened; the bake authors into its edit target (the root layer,
in memory: File > Save Overrides As... keeps the results) and writes the VDB and atlas files
beside that layer.  Status lines go to usdview's status bar (usdviewApi.PrintStatus).
"""

from __future__ import annotations

from usdlightvol.errors import BakeError

from .commands import bake_stage


def bake_command(usdviewApi, **options):
    """Bake every light volume of usdview's stage; returns the BakeResult (None on a BakeError,
    which is shown in the status bar instead of a traceback)."""
    status = getattr(usdviewApi, "PrintStatus", print)
    stage = getattr(usdviewApi, "stage", None)
    try:
        result = bake_stage(stage, log=print, **options)
    except BakeError as e:
        status(f"usdlightvol: {e}")
        return None
    baked = sum(1 for v in result.volumes if v.baked)
    status(f"usdlightvol: {baked} of {len(result.volumes)} light volumes baked in {result.seconds:.1f} s")
    return result
