"""Content hashes of what a volume's bake depends on, and the decision to skip it.

Each baked volume records `lightVolume:stats:inputsHash`, one string

    "<digest> geometry:<d> lights:<d> volume:<d> settings:<d> baker:<d>"

(blake2b-256 of the parts' digests; each part a 16-hex-digit digest) of:

- file paths (textures) relative to the root layer's folder, so a copied shot folder hashes
  the same;
- geometry: every field of the scene as the bake read it (bake-frame vertices and origin, the
  centre of the geometry's bounds, triangles, per-triangle albedo, emission and sidedness, prim
  paths, light-link paths, and any other field the reader adds), so a changed mesh, material, texture-derived albedo, visibility
  or time sample reaches every volume (diffuse paths are unbounded: any lit surface can bounce
  light into any volume);
- lights: each UsdLux light as read (every field of its Light object, dome texels included,
  positions in world space) and its light-link membership of the geometry and of this volume
  (never of other volumes), but only the lights that can reach the volume: a light whose link
  collection includes neither the volume prim nor any geometry prim cannot add to the volume,
  directly or through a bounce, so changing it does not re-bake it;
- volume: the prim path (its random-stream key), world matrix and resolution (pack-time
  inputs such as exposure or dering are re-applied to kept volumes, so they are left out);
- settings: every option that changes the numbers (options.NUMBERS: samples actually used,
  seed, max_depth, qmc, target_error, time_budget, max_samples and the technique switches:
  cache, mis, nee_alone, spherical_rect_min_solid_angle) and the work-unit block size;
- baker: the package version, HASH_SCHEME and TRANSPORT (a bake by an older integrator is
  not kept).

A re-bake skips a volume whose recorded hash equals the new one and whose earlier VDB still
exists, keeping its results as lightVolume:bake = false does; force re-bakes all.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import os
from dataclasses import dataclass

import numpy as np
from pxr import Sdf, Usd

from usdlightvol.pipeline.workunits import block_voxels
from usdlightvol.scene.scene import Scene
from usdlightvol.usd import schema
from usdlightvol.usd.volumes import LightVolume
from usdlightvol.version import VERSION

INPUTS_HASH = "lightVolume:stats:inputsHash"
HASH_SCHEME = 1  # bump when the hash's meaning changes
TRANSPORT = 4  # bump when the same inputs bake to other numbers (2: 2026-12-15 cache cells, NEE alone;
# 3: 2026-12-24 one cache per volume, the bake frame from the geometry alone; 4: probes in gaps invalid)
PARTS = ("geometry", "lights", "volume", "settings", "baker")
_SCENE_SKIP = {"lights", "volumes", "warnings", "approximations"}


def _feed(h, obj, depth: int = 0, anchor: str | None = None) -> None:
    """Feed a canonical, type-tagged serialisation of obj (numbers, strings, arrays, containers,
    dataclasses and plain objects by their attributes) into the hash h.  With an anchor (the
    folder of the stage's root layer), a string that is an absolute path of a file inside it, or
    of any existing file, is fed relative to it: a shot folder copied elsewhere hashes the same."""
    if depth > 12:
        h.update(b"<deep>")
        return
    if obj is None or isinstance(obj, (bool, np.bool_)):
        h.update(f"<{obj!r}>".encode())
    elif isinstance(obj, (int, np.integer)):
        h.update(b"i" + str(int(obj)).encode() + b";")
    elif isinstance(obj, (float, np.floating)):
        h.update(b"f" + np.float64(obj).tobytes())
    elif isinstance(obj, str):
        if anchor is not None and os.path.isabs(obj) and (obj.startswith(anchor) or os.path.exists(obj)):
            obj = "@layer/" + os.path.relpath(obj, anchor)
        h.update(b"s" + str(len(obj)).encode() + b":" + obj.encode())
    elif isinstance(obj, bytes):
        h.update(b"b" + str(len(obj)).encode() + b":" + obj)
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        h.update(b"a" + a.dtype.str.encode() + str(a.shape).encode())
        h.update(a.tobytes() if a.dtype != object else repr(a.tolist()).encode())
    elif isinstance(obj, (list, tuple)):
        h.update(b"[" + str(len(obj)).encode() + b":")
        for x in obj:
            _feed(h, x, depth + 1, anchor)
        h.update(b"]")
    elif isinstance(obj, dict):
        h.update(b"{")
        for k in sorted(obj, key=str):
            _feed(h, str(k), depth + 1, anchor)
            _feed(h, obj[k], depth + 1, anchor)
        h.update(b"}")
    elif isinstance(obj, (Sdf.AssetPath, Sdf.Path)):
        _feed(h, str(obj), depth + 1, anchor)
    elif dataclasses.is_dataclass(obj):
        h.update(type(obj).__name__.encode())
        for f in dataclasses.fields(obj):
            if f.name != "link":
                _feed(h, f.name, depth + 1, anchor)
                _feed(h, getattr(obj, f.name), depth + 1, anchor)
    elif hasattr(obj, "__dict__"):
        h.update(type(obj).__name__.encode())
        _feed(h, {k: v for k, v in vars(obj).items() if not k.startswith("_") and not callable(v)}, depth + 1, anchor)
    else:
        h.update(type(obj).__name__.encode())


def digest(*objs, anchor: str | None = None) -> str:
    """16 hex digits of the canonical hash of objs (file paths relative to `anchor`, a folder)."""
    h = hashlib.blake2b(digest_size=8)
    for o in objs:
        _feed(h, o, 0, anchor)
    return h.hexdigest()


def anchor_of(stage: Usd.Stage, in_path: str | None) -> str | None:
    """The folder file paths in a stage's hashes are taken relative to: its root layer's (None
    for a stage with no file on disk)."""
    path = in_path or stage.GetRootLayer().realPath
    return os.path.dirname(os.path.realpath(path)) + os.sep if path else None


def geometry_digest(scene: Scene, anchor: str | None = None) -> str:
    """Digest of every scene field a bake traces against (all but lights, volumes, messages)."""
    return digest(
        {f.name: getattr(scene, f.name) for f in dataclasses.fields(scene) if f.name not in _SCENE_SKIP}, anchor=anchor
    )


def _geometry_paths(scene: Scene) -> list[str]:
    return list(scene.link_paths or scene.prim_paths)


def light_reaches(light, volume_path: str, geometry_paths: list[str]) -> bool:
    """False only when the light provably adds nothing to the volume: its link collection
    includes neither the volume prim nor any geometry prim."""
    if getattr(light, "link", None) is None:
        return True
    return light.illuminates(volume_path) or any(light.illuminates(p) for p in geometry_paths)


def light_digest(light, origin: np.ndarray, anchor: str | None = None) -> str:
    """Digest of a light as read (every field, link collection aside), its positions in world
    space to float32 precision: the bake frame moves with the geometry (scene.py), and a light
    that did not move must not look changed when only the geometry did."""
    world = copy.copy(light)
    world.translate(-np.asarray(origin, np.float64))  # assigns new position arrays (never in place)
    for k, v in vars(world).items():
        if v is not vars(light).get(k) and isinstance(v, np.ndarray) and v.dtype.kind == "f":
            setattr(world, k, v.astype(np.float32))
    return digest(world, anchor=anchor)


def link_membership(light, paths: list[str]) -> list[bool] | None:
    """Which of `paths` the light's link collection includes (None: an unlinked light)."""
    if getattr(light, "link", None) is None:
        return None
    return [bool(light.illuminates(p)) for p in paths]


def settings_digest(numbers: dict) -> str:
    """Digest of the bake options the traced values depend on (options.NUMBERS, the samples as
    used, technique switches included) and the work-unit block size."""
    return digest(dict(numbers, block=block_voxels(int(numbers["samples"]))))


def volume_digest(vol: LightVolume) -> str:
    return digest(vol.path, np.asarray(vol.world, np.float64), tuple(int(r) for r in vol.resolution))


def baker_digest() -> str:
    return digest(VERSION, HASH_SCHEME, TRANSPORT)


@dataclass
class InputsHash:
    """A volume's inputs hash: the total digest and its parts."""

    total: str
    parts: dict[str, str]

    def text(self) -> str:
        """The authored form: "<total> geometry:<d> lights:<d> ..."."""
        return " ".join([self.total] + [f"{k}:{self.parts[k]}" for k in PARTS])

    @staticmethod
    def parse(text) -> InputsHash | None:
        if not isinstance(text, str) or not text.strip():
            return None
        first, *rest = text.split()
        parts = dict(p.split(":", 1) for p in rest if ":" in p)
        return InputsHash(first, parts)


def volume_hashes(scene: Scene, numbers: dict, anchor: str | None = None) -> dict[str, InputsHash]:
    """prim path -> InputsHash for every volume of the scene; numbers: the options that change
    the numbers (Recipe.numbers); anchor: the folder file paths are hashed relative to."""
    geo = geometry_digest(scene, anchor)
    paths = _geometry_paths(scene)
    lights = [
        (light, digest(light_digest(light, scene.origin, anchor), link_membership(light, paths)))
        for light in scene.lights
    ]
    common = {"geometry": geo, "settings": settings_digest(numbers), "baker": baker_digest()}
    out = {}
    for vol in scene.volumes:  # each from its own inputs alone: adding a volume re-bakes no other
        reaching = [
            digest(d, link_membership(light, [vol.source]))  # a generated child is linked as its parent
            for light, d in lights
            if light_reaches(light, vol.source, paths)
        ]
        parts = dict(common, lights=digest(reaching), volume=volume_digest(vol))
        total = hashlib.blake2b(" ".join(f"{k}:{parts[k]}" for k in PARTS).encode(), digest_size=32).hexdigest()
        out[vol.path] = InputsHash(total, parts)
    return out


def recorded(prim: Usd.Prim) -> InputsHash | None:
    """The inputs hash an earlier bake authored on the prim, or None (also for no prim: an
    existing -o layer that is not an earlier output of this stage)."""
    if not prim or not prim.IsValid():
        return None
    attr = prim.GetAttribute(INPUTS_HASH)
    return InputsHash.parse(attr.Get()) if attr and attr.HasAuthoredValue() else None


def has_results(prim: Usd.Prim) -> bool:
    """True when the prim points at an earlier VDB that exists."""
    attr = prim.GetAttribute(schema.VDB_FILE)
    value = attr.Get() if attr else None
    return isinstance(value, Sdf.AssetPath) and bool(value.resolvedPath)


def earlier_stage(st: Usd.Stage, mode: str, layer) -> Usd.Stage:
    """The stage holding a volume's earlier results: the existing output layer of a bake into a
    new layer (-o, which sublayers the input), else the stage baked itself."""
    if mode == "sublayer" and layer is not None and layer.is_file():
        try:
            out = Usd.Stage.Open(str(layer))
        except Exception:  # an unreadable earlier output: everything re-bakes
            return st
        if out is not None:
            return out
    return st


def decide(prim: Usd.Prim, new: InputsHash, force: bool) -> tuple[bool, str]:
    """(bake it, why) for a volume with lightVolume:bake true."""
    if force:
        return True, "forced"
    old = recorded(prim)
    if old is None:
        return True, "no earlier bake"
    if not has_results(prim):
        return True, "earlier results missing"
    if old.total == new.total:
        return False, "unchanged"
    changed = [k for k in PARTS if old.parts.get(k) != new.parts[k]]
    return True, "changed: " + ", ".join(changed or ["inputs"])
