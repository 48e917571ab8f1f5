"""Opening stages with errors that name the file instead of a traceback."""
from __future__ import annotations

import os

from pxr import Sdf, Tf, Usd

from .errors import BakeError


def open_stage(path: str) -> Usd.Stage:
    if not os.path.exists(path):
        raise BakeError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise BakeError(f"{path}: not a file")
    try:
        layer = Sdf.Layer.FindOrOpen(path)
    except Tf.ErrorException as e:
        raise BakeError(f"{path}: cannot read USD: {_first_line(e)}") from None
    if layer is None:
        raise BakeError(f"{path}: cannot read USD (not a USD file or malformed)")
    for sub in layer.subLayerPaths:
        resolved = layer.ComputeAbsolutePath(sub)
        if not Sdf.Layer.FindOrOpen(resolved) if _exists(resolved) else True:
            raise BakeError(f"{path}: sublayer not found: {sub}")
    try:
        stage = Usd.Stage.Open(layer)
    except Tf.ErrorException as e:
        raise BakeError(f"{path}: cannot open stage: {_first_line(e)}") from None
    if stage is None:
        raise BakeError(f"{path}: cannot open stage")
    return stage


def _exists(p: str) -> bool:
    try:
        return os.path.exists(p)
    except (TypeError, ValueError):
        return False


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("Error in"):
            return line
    return text.splitlines()[0] if text else type(e).__name__
