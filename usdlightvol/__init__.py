"""usdlightvol: bakes L1 spherical-harmonic light volumes from OpenUSD stages.

Convention everywhere: E(n) / pi ~= L0 + dot(L1, n) per colour channel (L1 in world axes).

    import usdlightvol
    result = usdlightvol.bake("stage.usda")            # or a live Usd.Stage (see bake's doc)
    values = usdlightvol.evaluate(stage, points, normals)

Every failure a user can cause is a BakeError with a one-line message naming the file, prim or
argument (BakeCancelled when a bake was stopped, BakeBusy when another bake holds its output).
"""

from __future__ import annotations

try:
    import pxr.Usd  # noqa: F401  (OpenUSD: usd-core from the `usd` extra, or the host's own)
except ImportError:  # pragma: no cover - depends on the environment
    raise ImportError(
        "usdlightvol needs OpenUSD's Python bindings (pxr): pip install 'usdlightvol[usd]', or "
        "run inside a host that brings its own pxr (Houdini, Maya with mayaUsd, Omniverse Kit)"
    ) from None

from usdlightvol.usd.schema import register as _register

_register()

from usdlightvol.errors import BakeBusy, BakeCancelled, BakeError  # noqa: E402
from usdlightvol.pipeline.bake import BakeOptions, BakeResult, bake  # noqa: E402
from usdlightvol.runtime.evaluate import evaluate, evaluate_sh  # noqa: E402

__all__ = ["bake", "BakeOptions", "BakeResult", "BakeError", "BakeCancelled", "BakeBusy", "evaluate", "evaluate_sh"]
__version__ = "0.1.0"
