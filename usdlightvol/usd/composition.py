"""Tolerant composition: which composition errors a bake survives, and what they are called.

An unloadable reference or payload (a missing file, a prim path not in it, a `.mtlx` document
that usd-core cannot read as a layer) leaves its prim composed without that arc; the rest of
the stage still bakes.  Each such error becomes one warning naming the prim and the arc.
Anything else (a missing sublayer, an arc cycle, a permission error) leaves the root layer
stack itself incomplete and stays an error, as do all errors under `strict`.

`.mtlx` arcs are also collected (`mtlx_arcs`) so that materials.py can read the MaterialX
document with the MaterialX library and match its materials by name.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass

from pxr import Pcp, Usd

from usdlightvol.errors import BakeError

TOLERATED = {
    Pcp.ErrorType_InvalidAssetPath,
    Pcp.ErrorType_MutedAssetPath,
    Pcp.ErrorType_UnresolvedPrimPath,
    Pcp.ErrorType_InvalidReferenceOffset,
}

_ASSET = re.compile(r"@([^@]*)@")
_ARC = re.compile(r"\b(reference|payload)\b")


@dataclass(frozen=True)
class MtlxArc:
    """A reference or payload on `prim` to `target` (a prim path) inside the MaterialX document `file`."""

    prim: str
    file: str  # resolved absolute path ('' when it does not exist)
    target: str  # the arc's prim path in the document ('' for none)


def tolerated(error) -> bool:
    return getattr(error, "errorType", None) in TOLERATED


def describe(error) -> str:
    """One line: the prim, the arc and what went wrong."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    site = getattr(error, "rootSite", None)
    prim = str(site.path) if site is not None else "?"
    arc = _ARC.search(text)
    asset = _ASSET.search(text)
    kind = arc.group(1) if arc else "arc"
    target = asset.group(1) if asset else ""
    if target.lower().split(":SDF_FORMAT_ARGS")[0].endswith(".mtlx"):
        return (
            f"{prim}: {kind} to MaterialX document @{os.path.basename(target)}@ cannot be composed by USD; "
            "its materials are read with the MaterialX library, the prim bakes without the arc"
        )
    if getattr(error, "errorType", None) == Pcp.ErrorType_UnresolvedPrimPath:
        return f"{prim}: {kind} target prim not found ({text}); the prim bakes without it"
    what = "cannot be opened" if asset else text
    return f"{prim}: {kind} @{target}@ {what}; the prim bakes without it"


def check(stage: Usd.Stage, strict: bool = False) -> list[str]:
    """Warnings for the stage's tolerated composition errors; BakeError for the rest, or for
    any error when strict."""
    errors = list(stage.GetCompositionErrors())
    name = stage.GetRootLayer().identifier
    fatal = [e for e in errors if strict or not tolerated(e)]
    if fatal:
        more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
        first = describe(fatal[0]) if tolerated(fatal[0]) else _first_line(fatal[0])
        hint = " (--strict)" if strict and tolerated(fatal[0]) else ""
        raise BakeError(f"{name}: does not compose{hint}: {first}{more}")
    return [describe(e) for e in errors]


def mtlx_arcs(stage: Usd.Stage) -> list[MtlxArc]:
    """Every reference or payload to a `.mtlx` file authored on a composed prim (from the specs
    of its prim stack, each resolved against the layer that authored it)."""
    out: list[MtlxArc] = []
    seen: set[str] = set()
    for error in stage.GetCompositionErrors():
        site = getattr(error, "rootSite", None)
        if site is None or ".mtlx" not in str(error).lower():
            continue
        prim = stage.GetPrimAtPath(site.path)
        if not prim or str(site.path) in seen:
            continue
        seen.add(str(site.path))
        for spec in prim.GetPrimStack():
            items = list(spec.referenceList.GetAddedOrExplicitItems()) + list(
                spec.payloadList.GetAddedOrExplicitItems()
            )
            for arc in items:
                if not arc.assetPath.lower().endswith(".mtlx"):
                    continue
                path = spec.layer.ComputeAbsolutePath(arc.assetPath) if not spec.layer.anonymous else arc.assetPath
                out.append(MtlxArc(str(site.path), path if os.path.isfile(path) else "", str(arc.primPath)))
    return out


def _first_line(e) -> str:
    text = str(e).strip()
    line = text.splitlines()[0].strip() if text else type(e).__name__
    if " : " in line:
        line = line.split(" : ", 1)[1]
    return line.strip().strip("'").strip()


def layer_units(stage: Usd.Stage) -> list[str]:
    """A warning for each used layer (the session layer aside) that authors a metersPerUnit or
    upAxis different from the stage's; USD reads both from the root layer only, so such a
    layer's geometry is baked at the stage's units, unconverted."""
    root = stage.GetRootLayer()
    mpu = root.pseudoRoot.GetInfo("metersPerUnit") if root.pseudoRoot.HasInfo("metersPerUnit") else 0.01
    up = root.pseudoRoot.GetInfo("upAxis") if root.pseudoRoot.HasInfo("upAxis") else "Y"
    session = stage.GetSessionLayer()
    out = []
    for layer in stage.GetUsedLayers():
        if layer == root or layer == session or layer.anonymous and layer.identifier.endswith("-session.usda"):
            continue
        pr = layer.pseudoRoot
        diffs = []
        if pr.HasInfo("metersPerUnit") and abs(float(pr.GetInfo("metersPerUnit")) - float(mpu)) > 1e-9 * float(mpu):
            diffs.append(f"metersPerUnit {pr.GetInfo('metersPerUnit'):g} (stage {float(mpu):g})")
        if pr.HasInfo("upAxis") and str(pr.GetInfo("upAxis")) != str(up):
            diffs.append(f"upAxis {pr.GetInfo('upAxis')} (stage {up})")
        if diffs:
            verb = "differs" if len(diffs) == 1 else "differ"
            out.append(
                f"{layer.identifier}: {' and '.join(diffs)} {verb} from the stage's; USD does not "
                "convert referenced layers, so its geometry bakes in the stage's units and axes"
            )
    return out
