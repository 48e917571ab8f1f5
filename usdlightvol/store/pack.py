"""Packing the atlas: per-volume colour correction and deringing of the SH islands.

The VDB files keep the raw baked SH; the atlas carries what the runtime should show: each
volume's values colour-corrected (colour.py: lightVolume:exposure, :shadows, :highlights) and
then deringed when its lightVolume:dering is "vrc" (unauthored: the bake's or the pack's
--dering decides, and a re-pack keeps what was applied before, lightVolume:atlas:dering).
`usdlightvol pack` (pipeline/repack.py) re-builds the atlas through `build` after such a
change, without re-baking.
"""

from __future__ import annotations

import logging

import numpy as np

from usdlightvol import sh
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import colour
from usdlightvol.usd import schema

log = logging.getLogger("usdlightvol")
HALF_TOLERANCE = 1e-3  # a mask in [0, 1] re-rounded to half floats moves by <= 2^-11


def dering_token(settings: dict, default: bool | None, previous: str | None = None) -> str:
    """The deringing to apply: the authored input, else the --dering default when given, else
    what was applied before, else none."""
    if settings.get(schema.DERING) is not None:
        return settings[schema.DERING]
    if default is not None:
        return "vrc" if default else "none"
    return previous if previous in schema.DERING_TOKENS else "none"


def prepared(L0: np.ndarray, L1: np.ndarray, settings: dict, dering: str) -> tuple[np.ndarray, np.ndarray]:
    """The values the atlas stores for one volume: colour-corrected, then deringed ("vrc")."""
    c0, c1 = colour.correct(
        L0,
        L1,
        settings.get(schema.EXPOSURE, 0.0),
        settings.get(schema.SHADOWS, 0.0),
        settings.get(schema.HIGHLIGHTS, 0.0),
    )
    if dering == "vrc":
        c1 = sh.dering(c0, c1)
    return c0, c1


def build(volumes: list[tuple[str, tuple[int, int, int], np.ndarray, np.ndarray, dict, str]]) -> atlas_io.Atlas:
    """volumes: (prim path, resolution, raw L0, raw L1, settings, dering token) -> the Atlas."""
    items = [(path, res, *prepared(L0, L1, s, d)) for path, res, L0, L1, s, d in volumes]
    at = atlas_io.build(items)
    at.dering = [d for *_, d in volumes]
    return at
