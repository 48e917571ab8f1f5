"""usdlightvol: bakes L1 spherical-harmonic light volumes from OpenUSD stages.

Convention everywhere: E(n) / pi ~= L0 + dot(L1, n) per colour channel (L1 in world axes).

    import usdlightvol
    result = usdlightvol.bake("stage.usda")            # or a live Usd.Stage (see bake's doc)
    values = usdlightvol.evaluate(stage, points, normals)

Every failure a user can cause is a BakeError with a one-line message naming the file, prim or
argument (BakeCancelled when a bake was stopped, BakeBusy when another bake holds its output).
"""

from __future__ import annotations

import os
import signal
import sys


def _interrupted_at_start(signum: int, frame: object) -> None:
    """SIGINT while the `usdlightvol` command starts (imports, nothing written yet): one line and
    exit 130, not a traceback from inside an import; cli.main puts Python's handler back."""
    os.write(2, b"usdlightvol: interrupted while starting; nothing was written\n")
    os._exit(128 + signal.SIGINT)


if os.path.basename(sys.argv[0] if sys.argv else "") == "usdlightvol":  # the console script is starting
    signal.signal(signal.SIGINT, _interrupted_at_start)  # first, before any import that takes time

from typing import TYPE_CHECKING  # noqa: E402

try:
    import pxr.Usd  # noqa: F401  (OpenUSD: usd-core from the `usd` extra, or the host's own)
except ImportError:  # pragma: no cover - depends on the environment
    raise ImportError(
        "usdlightvol needs OpenUSD's Python bindings (pxr): pip install 'usdlightvol[usd]', or "
        "run inside a host that brings its own pxr (Houdini, Maya with mayaUsd, Omniverse Kit)"
    ) from None

from usdlightvol.usd.schema import register as _register  # noqa: E402

_register()

from usdlightvol.errors import BakeBusy, BakeCancelled, BakeError  # noqa: E402
from usdlightvol.version import VERSION  # noqa: E402

if TYPE_CHECKING:  # what the lazy names below are, for type checkers
    from usdlightvol.options import BakeOptions
    from usdlightvol.pipeline.bake import bake
    from usdlightvol.pipeline.results import BakeResult
    from usdlightvol.runtime.evaluate import evaluate, evaluate_sh

__all__ = ["bake", "BakeOptions", "BakeResult", "BakeError", "BakeCancelled", "BakeBusy", "evaluate", "evaluate_sh"]
__version__ = VERSION

# bake, evaluate and the option types load on first use (PEP 562): `import usdlightvol` (and the
# CLI's start-up) stays light, and an environment without working compiled kernels fails with a
# one-line BakeError (numeric/kernels.KernelsUnavailable) where the CLI reports it, not at import.
_LAZY = {
    "bake": "usdlightvol.pipeline.bake",
    "BakeOptions": "usdlightvol.options",
    "BakeResult": "usdlightvol.pipeline.results",
    "evaluate": "usdlightvol.runtime.evaluate",
    "evaluate_sh": "usdlightvol.runtime.evaluate",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'usdlightvol' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
