"""The benches' helper modules for the tests: bench/<name>.py loaded by its path.

    from tests.support.bench import cases      # bench/cases.py: shared scenes and closed forms
    from tests.support.bench import glsl       # bench/glsl.py: the GLSL include run on llvmpipe

bench/ is not a package: its scripts import their siblings as top-level modules (`import cases`),
as `python bench/x.py` puts bench/ on sys.path.  Here a module is registered in sys.modules under
that same top-level name, so a bench module loaded later that does `import cases` gets this one;
bench/ itself never goes on sys.path (and bench never imports tests/)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCH = Path(__file__).resolve().parents[2] / "bench"


def load(name: str) -> ModuleType:
    """bench/<name>.py as the top-level module `name`, executed once per session."""
    path = BENCH / f"{name}.py"
    mod = sys.modules.get(name)
    if mod is not None:
        if Path(getattr(mod, "__file__", None) or "").resolve() != path:
            raise ImportError(f"a module {name!r} other than {path} is already imported")
        return mod
    spec = importlib.util.spec_from_file_location(name, path) if path.is_file() else None
    if spec is None or spec.loader is None:
        raise ImportError(f"no bench module {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        del sys.modules[name]
        raise
    return mod


def __getattr__(name: str) -> ModuleType:
    """`from tests.support.bench import cases` loads bench/cases.py (on first use)."""
    if name.startswith("_") or not (BENCH / f"{name}.py").is_file():
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return load(name)
