"""Bit-exact fingerprints of the bundled samples' bakes, read only through public files.

A fingerprint is, per sample, the SHA-256 of every VDB grid's values, of the atlas's half-float
texels and of every authored `lightVolume:` / `pointLightVolume:` attribute (timings and the
inputs hash left out: they are not outputs of the transport), plus the mean L0 and the estimated
error for a tolerance check.  Only usdlightvol.bake, OpenVDB, OpenImageIO and pxr are used, so
the fingerprint does not depend on the package's internal layout.

    python -m tests.support.golden record   # write this platform's record (before a refactor):
                                            # golden.json, or golden.<cpu>.json on another CPU class
    python -m tests.support.golden check    # compare a fresh bake with this platform's record

Re-recorded only when the numbers change by design, with the reason here: 2026-12-24, the
radiance cache's parts (issue 23: no light through walls) changed the bytes of every cached
bake; each volume's mean L0 moved by at most 0.13 of its estimated error.  Then the stopping
rule decided on the neighbours (issue 23, item 2) changed the adaptive bake (cornell-default):
its mean L0 moved by 0.01 of its estimated error.  Then each volume's own cache (issue 23,
item 3: one cache per volume, seeded by its path) changed every cached bake: volume means moved
by 0.0003% (cornell) to 0.13% (tworooms); the cache-off bake is bit-identical.  Then the
two-pass validity pre-pass (open space decided in 16 directions) changed only the rays stat of
every sample: every grid and texel bit-identical.  2026-12-24: the platform names the CPU class
(cpu_class); golden.json's, recorded without that entry on the machines of the days before, is
taken as "avx2", and golden.avx512.json was recorded on an AVX-512 machine from the same tree
(its cache-free and courtyard, overlap and two-room bakes bit-identical to golden.json's).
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
        "cpu": cpu_class(),
    }


def cpu_class() -> str:
    """The widest x86 vector extension the CPU offers ("avx512", "avx2", ...; numpy's detection):
    on 2026-12-24 an AMD EPYC with AVX-512 and the very library versions of the record baked the
    cached Cornell and point-light samples 1e-4 (relative mean L0) apart from it, bits differing
    (the cause is not found: neither numpy's AVX-512 dispatch, NPY_DISABLE_CPU_FEATURES, nor
    numba's target CPU, NUMBA_CPU_NAME=generic, changes them), while the cache-free and the other
    samples' bakes are bit-identical.  So bit-identity is recorded per CPU class."""
    from numpy.core._multiarray_umath import __cpu_features__ as features

    for name, flag in (("avx512", "AVX512F"), ("avx2", "AVX2"), ("avx", "AVX"), ("sse2", "SSE2")):
        if features.get(flag):
            return name
    return "other"


def records() -> list[dict]:
    """Every recorded set of fingerprints: golden.json (the first) and golden.<cpu>.json."""
    return [json.loads(GOLDEN.read_text())] + [
        json.loads(p.read_text()) for p in sorted(GOLDEN.parent.glob("golden.*.json"))
    ]


def recorded_for(plat: dict[str, str]) -> dict | None:
    """The record made on this platform (libraries and CPU class), or None."""
    return next((r for r in records() if r["platform"] == plat), None)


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
    plat = platform()
    if verb == "record":  # into golden.json when it is this platform's record, else golden.<cpu>.json
        first = json.loads(GOLDEN.read_text())["platform"] if GOLDEN.exists() else plat
        path = GOLDEN if first == plat else GOLDEN.with_name(f"golden.{plat['cpu']}.json")
        path.write_text(json.dumps({"platform": plat, **now}, indent=1, sort_keys=True) + "\n")
        print(f"recorded {path}")
        return 0
    was = recorded_for(plat)
    if was is None:
        print(f"no record for {plat}: record one (python -m tests.support.golden record)")
        return 1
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
