"""The Omniverse Kit command (omniverse/usdlightvol.kit registers it in a menu; no Kit here)."""

from __future__ import annotations

from usdlightvol.errors import BakeError

from .commands import bake_stage


def bake_current_stage(stage, log=print, **options):
    """Bake the Kit context's stage in memory; a BakeError is logged, not raised into Kit."""
    if stage is None:
        log("usdlightvol: no stage is open")
        return None
    try:
        return bake_stage(stage, log=log, **options)
    except BakeError as e:
        log(f"usdlightvol: {e}")
        return None
