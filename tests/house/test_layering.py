"""The house: package imports run one way, from the folders at the top down to the bottom.

    numeric < usd < lights < scene < transport < store < runtime < views < pipeline < cli

(`errors`, `version`, `sh` and `options` sit at the bottom beside numeric/; `dcc/` above everything
but the package's own `__init__.py`, which nothing inside imports.)  A
module may import its own folder and any folder below it, never one above: a newcomer reads the
data flow off the folders (stage -> scene -> trace -> integrate -> store -> runtime)."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / "usdlightvol"
LAYERS = [
    "errors",
    "version",
    "sh",
    "options",
    "numeric",
    "usd",
    "lights",
    "scene",
    "transport",
    "store",
    "runtime",
    "views",
    "pipeline",
    "cli",
    "dcc",
    "__init__",  # the package's face (usdlightvol.bake, ...): nothing inside the package imports it
]
FLOOR = {name: i for i, name in enumerate(LAYERS)}
FLOOR.update(errors=0, version=0, sh=0, options=0, numeric=0)


def _part(dotted: str) -> str | None:
    """The folder (or top-level module) of an absolute usdlightvol name."""
    parts = dotted.split(".")
    if parts[0] != "usdlightvol":
        return None
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported top part) of every usdlightvol import in a module, function-local ones too."""
    tree = ast.parse(path.read_text())
    here = path.relative_to(PKG.parent).with_suffix("").parts
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module
                base = list(here[: -node.level])
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            targets = [name] if node.module or not node.level else [f"{name}.{a.name}" for a in node.names]
            if name == "usdlightvol":  # `from usdlightvol import x`: a submodule, or a name of __init__.py
                targets = [
                    f"usdlightvol.{a.name}"
                    if (PKG / a.name).is_dir() or (PKG / f"{a.name}.py").exists()
                    else "usdlightvol"
                    for a in node.names
                ]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        else:
            continue
        for t in targets:
            part = _part(t)
            if part is not None:
                out.append((node.lineno, part))
    return out


def test_no_import_runs_back_up():
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG)
        mine = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        if mine == "__init__":
            continue
        for line, part in _imports(path):
            if part in FLOOR and mine in FLOOR and FLOOR[part] > FLOOR[mine]:
                bad.append(f"usdlightvol/{rel}:{line} ({mine}) imports usdlightvol.{part}")
    assert not bad, "imports that run back up:\n" + "\n".join(bad)


def test_every_module_has_a_folder_of_the_house():
    """A new top-level module or folder must be given its floor here (and so a place in the flow)."""
    names = {
        p.stem if p.is_file() else p.name
        for p in PKG.iterdir()
        if (p.suffix == ".py" or (p.is_dir() and (p / "__init__.py").exists())) and p.stem != "__init__"
    }
    assert names <= set(FLOOR), f"not on a floor of the house: {sorted(names - set(FLOOR))}"
