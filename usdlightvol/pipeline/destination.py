"""Where a bake's results go: the layer written, the folder of the data files and their names,
checked before any work (formats, folders, files the input itself uses)."""

from __future__ import annotations

import hashlib
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Sdf, Usd

from usdlightvol.errors import BakeError
from usdlightvol.options import USD_LAYER_SUFFIXES
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume, slug
from usdlightvol.usd.writeback import check_replaceable, output_path, relative_asset


def check_output_name(output: Path) -> None:
    if output.suffix.lower() not in USD_LAYER_SUFFIXES:
        raise BakeError(
            f"{output}: the output must be a USD layer named .usda, .usdc or .usd "
            f"(got {output.suffix or 'no extension'})"
        )


def check_in_place(layer_path: Path) -> None:
    """An input layer authored in place must be in a format USD writes, and writable."""
    fmt = Sdf.FileFormat.FindByExtension(layer_path.suffix.lstrip(".")) if layer_path.suffix else None
    if fmt is None or not fmt.SupportsWriting() or layer_path.suffix.lower() not in USD_LAYER_SUFFIXES:
        raise BakeError(
            f"{layer_path}: USD cannot write {layer_path.suffix or 'this'} layers in place; bake into "
            "a new layer with -o OUT.usda (output=)"
        )
    check_replaceable(layer_path, "input layer")


def check_folder(folder: Path, what: str) -> None:
    if not folder.is_dir():
        raise BakeError(f"{folder}: {what} does not exist")
    if not os.access(folder, os.W_OK):
        raise BakeError(f"{folder}: {what} is not writable")


def data_stem(layer: Path) -> str:
    """The file-name prefix of a layer's data files, unique per layer in a folder: the stem of
    a .usda layer (shot.usda -> shot.lightvolumes.exr), the whole name of any other (shot.usdc ->
    shot.usdc.lightvolumes.exr), and of a .usda whose stem ends like a layer (a.usdc.usda), so
    that no two layers of one folder share a data file."""
    suffixes = {s.lower() for s in USD_LAYER_SUFFIXES}
    if layer.suffix.lower() == ".usda" and Path(layer.stem).suffix.lower() not in suffixes:
        return layer.stem
    return layer.name


@dataclass
class Destination:
    """Where a bake's results go."""

    layer: Path | None  # the layer file written (None: authored in memory only)
    data_dir: Path  # where the VDBs and the atlas go
    anchor: Path | None  # folder asset paths are relative to (None: absolute paths)
    stem: str  # file-name prefix of the data files
    mode: str  # "in-place", "sublayer", "flatten" or "live"
    _folders: dict[Path, str] = field(default_factory=dict, repr=False, compare=False)  # asset()'s folders

    @property
    def atlas_path(self) -> Path:
        """The packed atlas: <stem>.lightvolumes.exr in the data folder."""
        return self.data_dir / f"{self.stem}.lightvolumes.exr"

    def vdb_path(self, name: str) -> Path:
        """A volume's VDB: <stem>.<name>.vdb in the data folder (name from vdb_names)."""
        return self.data_dir / f"{self.stem}.{name}.vdb"

    def asset(self, path: Path) -> str:
        """An asset path to a file written: relative to the authoring layer's folder, or absolute
        when that layer is not on disk (a relative path could not be resolved).  Each folder is
        resolved (symlinks followed) once per bake, not once per file: the file itself is
        replaced by a rename, never followed."""
        path = Path(path)
        if path.parent not in self._folders:
            folder = path.parent.resolve()
            self._folders[path.parent] = (
                str(folder) if self.anchor is None else relative_asset(folder, self.anchor.resolve(), resolved=True)
            ).rstrip("/")
        return f"{self._folders[path.parent]}/{path.name}"

    def check_replaceable(self, volumes: list[LightVolume]) -> None:
        """Every file this bake will replace (the atlas, the VDBs of the volumes to bake) can be
        replaced: checked before the tracing."""
        names = vdb_names([v.path for v in volumes])
        check_replaceable(self.atlas_path)
        for v in volumes:
            if v.bake:
                check_replaceable(self.vdb_path(names[v.path]))

    def check_no_clash(self, st: Usd.Stage, volumes: list[LightVolume], names: dict[str, str]) -> None:
        """A bake into another layer never overwrites data files the input's own opinions use."""
        if self.mode in ("in-place", "live"):
            return
        inputs = {
            Path(a.resolvedPath).resolve()
            for v in volumes
            for a in (_asset(st, v.path, schema.VDB_FILE), _asset(st, v.path, schema.ATLAS_FILE))
            if a
        }
        mine = {self.atlas_path.resolve()} | {self.vdb_path(n).resolve() for n in names.values()}
        clash = inputs & mine
        if clash:
            raise BakeError(f"{sorted(clash)[0]}: the input stage uses this file; choose another output name")


def destination(st: Usd.Stage, live: bool, in_path: str, output, data_dir) -> Destination:
    data = Path(data_dir).resolve() if data_dir is not None else None
    if output is not None:
        out = output_path(output, "output")
        check_output_name(out)
        used = {Path(l.realPath).resolve() for l in st.GetUsedLayers() if l.realPath}
        if out in used:
            raise BakeError(
                f"{out}: the output is a layer of the input stage; omit -o to author into the input, or name a new file"
            )
        dirty = live and (not in_path or any(l.dirty for l in st.GetLayerStack(includeSessionLayers=True)))
        mode = "flatten" if dirty else "sublayer"
        return Destination(out, data or out.parent, out.parent, data_stem(out), mode)
    if live:
        target = st.GetEditTarget().GetLayer()
        if not target.GetFileFormat().SupportsEditing():
            raise BakeError(
                f"{target.identifier}: the edit target's format cannot be edited; set another edit "
                "target layer, or pass output="
            )
        if target.realPath:
            where = Path(target.realPath).resolve().parent
            return Destination(None, data or where, where, data_stem(Path(target.realPath)), "live")
        if data is None:
            raise BakeError(
                f"{target.identifier}: the edit target is not a file on disk; pass data_dir= (a folder "
                "for the VDB and atlas files) or output= (a new layer holding the stage and the bake)"
            )
        root = st.GetRootLayer().realPath
        name = data_stem(Path(root)) if root else "stage"
        return Destination(None, data, None, name, "live")
    layer = Path(in_path).resolve()
    check_in_place(layer)
    return Destination(layer, data or layer.parent, layer.parent, data_stem(layer), "in-place")


def vdb_names(paths: list[str]) -> dict[str, str]:
    """A file-name part per volume prim path; paths whose slugs collide get a short hash."""
    slugs = [slug(p) for p in paths]
    count = Counter(slugs)
    return {p: s if count[s] == 1 else f"{s}-{hashlib.sha1(p.encode()).hexdigest()[:6]}" for p, s in zip(paths, slugs)}


def _asset(st: Usd.Stage, prim_path: str, name: str):
    """The resolved asset authored at prim_path.name, or None (also for no such prim: a
    generated child volume not authored yet)."""
    prim = st.GetPrimAtPath(prim_path)
    attr = prim.GetAttribute(name) if prim else None
    value = attr.Get() if attr else None
    return value if isinstance(value, Sdf.AssetPath) and value.resolvedPath else None
