"""The runtime export: everything an engine needs without USD, as one JSON file.

    usdlightvol export-runtime STAGE -o runtime.json

The file (`runtime.schema.json` in the package is its JSON Schema) holds the atlas (file,
relative to the JSON; size; layout), the volumes in shader order (additive first, then by
weight; blend.py), each with its current inverse world matrix, per-texture UVW min and scale,
colour x intensity, weight, additive flag, blend width (metres) and its per-axis inverse in
local units, the L1 rotation (inverse baked times current) and its baked-shadow mask's UVW min
and scale (null without one), plus the point-light records with their shadow slot (-1: none).
Matrices are row-major in USD's row-vector convention (p_local = [p, 1] @ worldToLocal);
a column-vector engine (GLSL, HLSL mul(M, v)) uses the transpose.

`load(path)` reads it back into a `Runtime` whose `evaluate` gives what usdlightvol.evaluate
gives for the stage; `shader_buffers` packs it as the float4 arrays the GLSL / HLSL includes
(usdlightvol/runtime/shaders) read.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pxr import UsdGeom

from usdlightvol.errors import BakeError
from usdlightvol.runtime import blend, modes, pointlights
from usdlightvol.store import atlas as atlas_io
from usdlightvol.usd import schema

FORMAT = "usdlightvol-runtime"
VERSION = 2  # 2: baked-shadow masks (shadowUvwMin / Scale, shadowSlot)
SCHEMA_FILE = Path(__file__).resolve().parent / "runtime.schema.json"
SHADER_DIR = Path(__file__).resolve().parent / "shaders"
GLSL_INCLUDE = SHADER_DIR / "usdlightvol.glsl"
HLSL_INCLUDE = SHADER_DIR / "usdlightvol.hlsl"
MODE_CODES = {"linear": 0, "geomerics": 1, "zh3": 2}
CONVENTION = "E(n)/pi ~= L0 + dot(L1, n); L0 = mean radiance; L1 = (1/2pi) int L w dw; world axes"
VOLUME_VEC4S = 17  # float4 rows per volume in shader_buffers
LIGHT_VEC4S = 6  # float4 rows per point light
KIND_CODES = {"point": 0, "spot": 1, "rect": 2, "disk": 3}


def _finite(x) -> list:
    arr = np.asarray(x, np.float64)
    return [float(v) if np.isfinite(v) else 1e30 for v in arr.ravel()]


def to_dict(stage, json_dir: str | os.PathLike, time=None) -> dict:
    """The export of a stage (a Usd.Stage or path) with the atlas path relative to json_dir;
    the volumes' transforms and inputs at USD time `time` (None: default time)."""
    from usdlightvol.runtime.evaluate import _as_stage, _timecode, runtime_lights, runtime_volumes
    from usdlightvol.usd.writeback import relative_asset

    st = _as_stage(stage)
    tc = _timecode(time)
    volumes, atlases = runtime_volumes(st, tc)
    if not volumes:
        raise BakeError(f"{st.GetRootLayer().identifier}: no baked light volumes to export (run usdlightvol bake)")
    if len(atlases) > 1:
        raise BakeError(
            f"the volumes use {len(atlases)} atlas files ({', '.join(atlases)}); run `usdlightvol pack` "
            "so that they share one"
        )
    image = atlas_io.read(atlases[0])
    D, H, W, _ = image.shape
    mpu = UsdGeom.GetStageMetersPerUnit(st)
    vols = []
    for i in blend.order(volumes):
        v = volumes[i]
        prim = st.GetPrimAtPath(v.path)
        attr = prim.GetAttribute(schema.SMOOTH_BLENDING)
        width = float(attr.Get(tc)) if attr and attr.HasAuthoredValue() else schema.FALLBACKS[schema.SMOOTH_BLENDING]
        vols.append(
            {
                "path": v.path,
                "worldToLocal": _finite(v.world_to_local),
                "uvwMin": v.uvw_min.tolist(),
                "uvwScale": v.uvw_scale.tolist(),
                "color": _finite(v.colour),
                "weight": float(v.weight),
                "additive": bool(v.additive),
                "blendWidth": width,
                "invEdge": _finite(v.inv_edge),
                "rotation": _finite(v.rotation),
                "shadowUvwMin": None if v.shadow_uvw is None else _finite(v.shadow_uvw[0]),
                "shadowUvwScale": None if v.shadow_uvw is None else _finite(v.shadow_uvw[1]),
            }
        )
    lights = []
    for lt in runtime_lights(st):
        lights.append(
            {
                "path": lt.path,
                "kind": lt.kind,
                "position": _finite(lt.position),
                "color": _finite(lt.colour),
                "rangeSquared": float(lt.range) ** 2,
                "direction": _finite(lt.direction),
                "cosConeAngle": float(lt.cos_cone),
                "cosSmoothStart": float(lt.cos_smooth),
                "size": float(lt.size),
                "axisU": _finite(lt.axis_u),
                "axisV": _finite(lt.axis_v),
                "shadowSlot": int(lt.shadow_slot),
            }
        )
    return {
        "format": FORMAT,
        "version": VERSION,
        "convention": CONVENTION,
        "metersPerUnit": float(mpu),
        "atlas": {
            "file": relative_asset(atlases[0], json_dir),
            "size": [int(W), int(H), int(D)],
            "encoding": "half RGBA OpenEXR",
            "layout": atlas_io.LAYOUT,
            "textures": ["L0.r L0.g L0.b L1r.z", "L1r.x L1g.x L1b.x L1g.z", "L1r.y L1g.y L1b.y L1b.z"],
        },
        "additiveMaxOverdraw": blend.MAX_OVERDRAW,
        "additiveCount": sum(1 for v in vols if v["additive"]),
        "volumes": vols,
        "pointLights": lights,
    }


def _dumps(data: dict) -> str:
    """JSON with one level of indentation and every list of numbers on one line."""
    text = json.dumps(data, indent=1)
    return re.sub(r"\[\s+([-0-9.eE+,\s]+?)\s+\]", lambda m: "[" + " ".join(m.group(1).split()) + "]", text) + "\n"


def export(stage, output: str | os.PathLike, time=None) -> dict:
    """Write the export of a stage to output (atomically) at USD time `time`; returns it."""
    from usdlightvol.runtime.evaluate import _as_stage
    from usdlightvol.usd.writeback import AtomicFiles, output_path, stage_files

    st = _as_stage(stage)
    out = output_path(output, "runtime export", stage_files(st))
    if not out.parent.is_dir():
        raise BakeError(f"{out.parent}: output folder does not exist")
    data = to_dict(st, out.parent, time)
    with AtomicFiles() as files:
        Path(files.reserve(out)).write_text(_dumps(data))
    return data


@dataclass
class Runtime:
    """An export read back: blend.RuntimeVolume records, the atlas image and the point lights."""

    volumes: list[blend.RuntimeVolume]
    image: np.ndarray
    lights: list[pointlights.PackedLight]
    max_overdraw: int
    data: dict

    def evaluate_sh(self, points) -> tuple[np.ndarray, np.ndarray]:
        """(L0 (N, 3), L1 (N, 3, 3)) at world points: the volumes blended, plus the point lights,
        each shadowed light times the blended mask channel of its slot (usdlightvol.evaluate_sh)."""
        from usdlightvol.runtime.evaluate import _vectors

        pts = _vectors("points", points)
        L0, L1, masks = blend.volume_sh(self.volumes, [self.image], pts, self.max_overdraw, shadows=True)
        if self.lights and len(pts):
            shadow = pointlights.light_factors(self.lights, masks)
            if shadow is None:
                p0, p1 = pointlights.evaluate_lights(self.lights, pts)
            else:
                p0, p1 = pointlights.evaluate_lights(self.lights, pts, shadow=shadow)
            L0, L1 = L0 + p0, L1 + p1
        return L0, L1

    def evaluate(self, points, normals, mode: str = "linear") -> np.ndarray:
        """(N, 3) E(n)/pi at world points, as usdlightvol.evaluate computes it for the stage."""
        from usdlightvol.runtime.evaluate import _vectors, unit_normals

        modes.check_mode(mode)
        pts = _vectors("points", points)
        L0, L1 = self.evaluate_sh(pts)
        return modes.evaluate(L0, L1, unit_normals(normals, len(pts)), mode)


def validate(data: dict) -> None:
    """BakeError unless data follows runtime.schema.json (needs the jsonschema package)."""
    import jsonschema

    try:
        jsonschema.validate(data, json.loads(SCHEMA_FILE.read_text()))
    except jsonschema.ValidationError as e:
        where = "/".join(str(p) for p in e.absolute_path) or "(top)"
        raise BakeError(f"runtime export does not follow its schema at {where}: {e.message}") from None


def load(path: str | os.PathLike) -> Runtime:
    """Read an export (and its atlas) back; BakeError naming the file when it is not one."""
    path = Path(os.fspath(path))
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise BakeError(f"{path}: cannot read the runtime export: {e}") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise BakeError(f'{path}: not a usdlightvol runtime export (no "format": "{FORMAT}")')
    image = atlas_io.read(str(path.parent / data["atlas"]["file"]))
    vols = [
        blend.RuntimeVolume(
            path=v["path"],
            world_to_local=np.array(v["worldToLocal"]).reshape(4, 4),
            uvw_min=np.array(v["uvwMin"]),
            uvw_scale=np.array(v["uvwScale"]),
            colour=np.array(v["color"]),
            weight=float(v["weight"]),
            additive=bool(v["additive"]),
            inv_edge=np.where(np.array(v["invEdge"]) >= 1e30, np.inf, np.array(v["invEdge"])),
            rotation=np.array(v["rotation"]).reshape(3, 3),
            shadow_uvw=None
            if v.get("shadowUvwMin") is None
            else (np.array(v["shadowUvwMin"], np.float64), np.array(v["shadowUvwScale"], np.float64)),
        )
        for v in data["volumes"]
    ]
    lights = [
        pointlights.PackedLight(
            lt["kind"],
            np.array(lt["position"]),
            np.array(lt["color"]),
            float(np.sqrt(lt["rangeSquared"])),
            np.array(lt["direction"]),
            float(lt["cosConeAngle"]),
            float(lt["cosSmoothStart"]),
            float(lt["size"]),
            np.array(lt["axisU"]),
            np.array(lt["axisV"]),
            path=lt["path"],
            baked_shadows=lt.get("shadowSlot", -1) >= 0,
            shadow_slot=int(lt.get("shadowSlot", -1)),
        )
        for lt in data["pointLights"]
    ]
    return Runtime(vols, image, lights, int(data["additiveMaxOverdraw"]), data)


def shader_buffers(data: dict) -> tuple[np.ndarray, np.ndarray]:
    """(volumes (V * 15, 4), lights (L * 5, 4)) float32 rows of an export's data, as the
    shader includes' uniform arrays lv_volumes / lv_lights hold them (volumes in shader order).

    Per volume (VOLUME_VEC4S rows): 0-3 the rows of worldToLocal (row-vector convention: GLSL
    mat4(rows) is its column-vector transpose, HLSL mul(float4(p, 1), float4x4(rows))), 4-6
    (uvwMin of texture t, 0), 7-9 (uvwScale of texture t, 0), 10 (colour x intensity,
    additive ? 1 : 0), 11 (1 / blend width in local units per axis, 0; 1e30 = hard edge),
    12-14 the rows of the L1 rotation (L1_world = L1 @ rotation), 15 (shadowUvwMin, 1 with a
    baked-shadow mask else 0), 16 (shadowUvwScale, 0).
    Per light (LIGHT_VEC4S rows): (position, kind code: point 0, spot 1, rect 2, disk 3),
    (colour, rangeSquared), (direction, cosConeAngle), (axisU, cosSmoothStart), (axisV, size),
    (shadowSlot 0-3 or -1, 0, 0, 0)."""
    vols = np.zeros((len(data["volumes"]) * VOLUME_VEC4S, 4), np.float32)
    for i, v in enumerate(data["volumes"]):
        r = vols[i * VOLUME_VEC4S : (i + 1) * VOLUME_VEC4S]
        r[0:4] = np.array(v["worldToLocal"]).reshape(4, 4)
        r[4:7, :3] = v["uvwMin"]
        r[7:10, :3] = v["uvwScale"]
        r[10, :3] = v["color"]
        r[10, 3] = 1.0 if v["additive"] else 0.0
        r[11, :3] = np.minimum(np.array(v["invEdge"]), 1e30)
        r[12:15, :3] = np.array(v["rotation"]).reshape(3, 3)
        if v.get("shadowUvwMin") is not None:
            r[15] = [*v["shadowUvwMin"], 1.0]
            r[16, :3] = v["shadowUvwScale"]
    lights = np.zeros((len(data["pointLights"]) * LIGHT_VEC4S, 4), np.float32)
    for i, lt in enumerate(data["pointLights"]):
        r = lights[i * LIGHT_VEC4S : (i + 1) * LIGHT_VEC4S]
        r[0] = [*lt["position"], KIND_CODES[lt["kind"]]]
        r[1] = [*lt["color"], lt["rangeSquared"]]
        r[2] = [*lt["direction"], lt["cosConeAngle"]]
        r[3] = [*lt["axisU"], lt["cosSmoothStart"]]
        r[4] = [*lt["axisV"], lt["size"]]
        r[5, 0] = lt.get("shadowSlot", -1)
    return vols, lights
