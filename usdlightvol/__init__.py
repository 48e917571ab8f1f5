"""usdlightvol: bakes L1 spherical-harmonic light volumes from OpenUSD stages.

Convention everywhere: E(n) / pi ~= L0 + dot(L1, n) per colour channel (L1 in world axes).

    import usdlightvol
    result = usdlightvol.bake("stage.usda")            # or a Usd.Stage
    values = usdlightvol.evaluate(stage, points, normals)
"""
from __future__ import annotations

from .schema import register as _register

_register()

from .baker import BakeOptions, BakeResult, bake  # noqa: E402
from .errors import BakeError  # noqa: E402
from .evaluate import evaluate  # noqa: E402

__all__ = ["bake", "BakeOptions", "BakeResult", "BakeError", "evaluate"]
__version__ = "0.1.0"
