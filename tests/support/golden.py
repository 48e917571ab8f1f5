"""Bit-exact fingerprints of the bundled samples' bakes, read only through public files.

A fingerprint is, per sample, the SHA-256 of every VDB grid's values, of the atlas's half-float
texels and of every authored `lightVolume:` / `pointLightVolume:` attribute (timings and the
inputs hash left out: they are not outputs of the transport), plus the mean L0 and the estimated
error for a tolerance check.  Only usdlightvol.bake, OpenVDB, OpenImageIO and pxr are used, so
the fingerprint does not depend on the package's internal layout.

    python -m tests.support.golden record   # write tests/support/golden.json (before a refactor)
    python -m tests.support.golden check    # compare a fresh bake with it

Re-recorded only when the numbers change by design, with the reason here: 2026-12-24, the
radiance cache's parts (issue 23: no light through walls) changed the bytes of every cached
bake; each volume's mean L0 moved by at most 0.13 of its estimated error.  Then the stopping
rule decided on the neighbours (issue 23, item 2) changed the adaptive bake (cornell-default):
its mean L0 moved by 0.01 of its estimated error.  Then each volume's own cache (issue 23,
item 3: one cache per volume, seeded by its path) changed every cached bake: volume means moved
by 0.0003% (cornell) to 0.13% (tworooms); the cache-off bake is bit-identical.  Then the
two-pass validity pre-pass (open space decided in 16 directions) changed only the rays stat of
every sample: every grid and texel bit-identical.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).with_name("golden.json")
SAMPLES = ("cornell", "courtyard", "overlap", "pointlights", "tworooms")
# key -> (sample, bake options over BAKE): every sample at a fixed count, and the Cornell room's
# default error-targeted bake, its whole-path (no cache) bake and a two-process bake
CASES = {
    **{n: (n, {}) for n in SAMPLES},
    "cornell-default": ("cornell", {"samples": None}),
    "cornell-nocache": ("cornell", {"cache": False}),
    "cornell-2workers": ("cornell", {"threads": 2}),
}
BAKE = {"samples": 64, "seed": 7, "threads": 1, "probes": True}
_SKIP = ("seconds", "inputsHash", "raysPerSecond")


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


def _vdb_grids(path: str) -> dict[str, str]:
    try:
        import pyopenvdb as vdb
    except ImportError:  # OpenVDB >= 11
        import openvdb as vdb
    out = {}
    for g in vdb.readAllGridMetadata(path):
        grid = vdb.read(path, g.name)
        lo, hi = grid.evalActiveVoxelBoundingBox()
        shape = tuple(int(h - l + 1) for l, h in zip(lo, hi))
        arr = np.zeros(shape + ((3,) if "Vec3" in type(grid).__name__ else ()), np.float32)
        grid.copyToArray(arr, ijk=lo)
        out[g.name] = _sha(arr)
    return out


def _atlas(path: str) -> str:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    pixels = np.asarray(inp.read_image(0, 0, 0, 4, oiio.HALF))
    inp.close()
    return _sha(pixels)


def _attributes(layer_path: str) -> dict[str, str]:
    from pxr import Usd

    st = Usd.Stage.Open(layer_path)
    out = {}
    for prim in st.Traverse():
        for a in prim.GetAttributes():
            n = a.GetName()
            if not n.startswith(("lightVolume:", "pointLightVolume:")) or any(s in n for s in _SKIP):
                continue
            if not a.HasAuthoredValue():
                continue
            v = a.Get()
            out[f"{prim.GetPath()}.{n}"] = str(v.path if hasattr(v, "resolvedPath") else v)
    return out


def platform() -> dict[str, str]:
    """The libraries whose arithmetic the bytes depend on: bit-identity is promised only between
    bakes on the same versions (elsewhere, agreement within the estimated error)."""
    import embreex
    import numba
    import OpenImageIO as oiio

    return {
        "numpy": np.__version__,
        "numba": numba.__version__,
        "embreex": getattr(embreex, "__version__", "?"),
        "oiio": str(getattr(oiio, "VERSION_STRING", getattr(oiio, "__version__", "?"))),
    }


def fingerprint(name: str, **overrides) -> dict:
    """Bake samples/NAME into a temporary folder and fingerprint what was written."""
    import usdlightvol

    src = ROOT / "samples" / name / f"{name}.usda"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{name}.baked.usda"
        res = usdlightvol.bake(str(src), output=str(out), **{**BAKE, **overrides})
        vdbs = {Path(v.vdb_file).name: _vdb_grids(v.vdb_file) for v in res.volumes}
        return {
            "vdb": vdbs,
            "atlas": _atlas(res.atlas_file),
            "attributes": _attributes(str(out)),
            "mean_L0": {v.path: v.mean_L0 for v in res.volumes},
            "error_L0": {v.path: v.error_L0 for v in res.volumes},
        }


def main(argv: list[str]) -> int:
    verb = argv[0] if argv else "check"
    now = {k: fingerprint(n, **o) for k, (n, o) in CASES.items()}
    if verb == "record":
        GOLDEN.write_text(json.dumps({"platform": platform(), **now}, indent=1, sort_keys=True) + "\n")
        print(f"recorded {GOLDEN}")
        return 0
    was = json.loads(GOLDEN.read_text())
    bad = 0
    for key in CASES:
        diff = compare(was[key], now[key])
        bad += bool(diff["different"])
        print(
            f"{key}: {'identical' if not diff['different'] else 'DIFFERENT ' + ', '.join(diff['different'])}"
            + (f" (new attributes: {', '.join(diff['new'])})" if diff["new"] else "")
        )
    return 1 if bad else 0


def compare(was: dict, now: dict) -> dict[str, list[str]]:
    """What differs between two fingerprints of one case: the VDB grids, the atlas and every
    recorded attribute ('different'); attributes authored now that were not recorded ('new')."""
    different = [
        f"{f}:{g}" for f in was["vdb"] for g in was["vdb"][f] if now["vdb"].get(f, {}).get(g) != was["vdb"][f][g]
    ]
    if now["atlas"] != was["atlas"]:
        different.append("atlas")
    different += [a for a in was["attributes"] if now["attributes"].get(a) != was["attributes"][a]]
    new = sorted(set(now["attributes"]) - set(was["attributes"]))
    return {"different": different, "new": new}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
