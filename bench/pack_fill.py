"""Atlas fill ratio with baked shadow masks: the SH atlas packed as one block with the mask
islands (the first implementation) against one packing of every island (shadowatlas.add_islands),
and a `pack` of an unchanged stage against the bake (evaluate at random points).

    .venv/bin/python bench/pack_fill.py          # about 30 s
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import cases
import numpy as np
from pxr import Sdf, Usd

import usdlightvol
from usdlightvol.pipeline import repack
from usdlightvol.runtime.evaluate import baked_volumes
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import vdb


def block_fill(layer: Path) -> tuple[float, float, int]:
    """(SH-only fill, fill with the SH atlas as one block plus the masks, mask count) from the VDBs."""
    st = Usd.Stage.Open(str(layer))
    sh, masks = [], []
    for prim in baked_volumes(st):
        d = vdb.read(prim.GetAttribute("lightVolume:vdb:file").Get().resolvedPath)
        sh.append((str(prim.GetPath()), d["resolution"], d["L0"].astype(float), d["L1"].astype(float)))
        if "shadow" in d:
            masks.append(np.array(d["shadow_resolution"]) + 2)
    at = atlas_io.build(sh)
    D, H, W, _ = at.image.shape
    if not masks:
        return at.fill_ratio, at.fill_ratio, 0
    _, ext = atlas_io.pack([np.array([W, H, D])] + masks)
    return at.fill_ratio, (at.island_voxels + sum(int(np.prod(m)) for m in masks)) / float(np.prod(ext)), len(masks)


def report(name: str, layer: Path, bake_fill: float | None) -> None:
    sh_only, block, n = block_fill(layer)
    rng = np.random.default_rng(0)
    st = Usd.Stage.Open(str(layer))
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for prim in baked_volumes(st):
        w2l = np.array(prim.GetAttribute("lightVolume:worldToLocal").Get(), float).reshape(4, 4)
        corners = np.array([[x, y, z, 1.0] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        c = corners @ np.linalg.inv(w2l)
        lo, hi = np.minimum(lo, c[:, :3].min(0)), np.maximum(hi, c[:, :3].max(0))
    p = rng.uniform(lo, hi, size=(20_000, 3))
    nrm = rng.normal(size=(20_000, 3))
    before = usdlightvol.evaluate(str(layer), p, nrm)
    r = repack.pack(layer)
    after = usdlightvol.evaluate(str(layer), p, nrm)
    rel = np.abs(after - before).max(axis=1) / np.maximum(np.abs(before).max(axis=1), 1e-9)
    baked = "-" if bake_fill is None else f"{100 * bake_fill:.1f}%"
    print(
        f"| {name} | {n} | {100 * sh_only:.1f}% | {100 * block:.1f}% | {baked} / "
        f"{100 * r.fill_ratio:.1f}% ({'x'.join(map(str, r.atlas_size))}) | {rel.max():.1e} |"
    )


def main() -> None:
    tmp = Path(tempfile.mkdtemp(prefix="packfill"))
    try:
        print(
            "| stage | masks | SH only | SH block + masks (before) | one packing: bake / pack (after) | "
            "pack vs bake, max relative evaluate difference |"
        )
        print("|---|---|---|---|---|---|")
        cases.sample_maker("make_tworooms").make(tmp / "tr.usda", fill=True)
        r = usdlightvol.bake(str(tmp / "tr.usda"), output=str(tmp / "tr_lit.usda"), samples=64)
        report("samples/tworooms", tmp / "tr_lit.usda", r.atlas_fill)
        (tmp / "sr").mkdir()
        layer = cases.baked_shadowed_rooms(tmp / "sr")
        report("two rooms + doorway + additive volume (shader tests)", layer, None)
        cases.sample_maker("make_overlap").make(tmp / "ov.usda")
        r = usdlightvol.bake(str(tmp / "ov.usda"), output=str(tmp / "ov_lit.usda"), samples=64, probes=False)
        report("samples/overlap", tmp / "ov_lit.usda", r.atlas_fill)
        st = Usd.Stage.Open(str(tmp / "ov.usda"))
        for path in ("/Overlap/Lights/Spot", "/Overlap/Lights/Panel"):
            st.GetPrimAtPath(path).CreateAttribute("pointLightVolume:bakedShadows", Sdf.ValueTypeNames.Bool).Set(True)
        st.GetRootLayer().Save()
        r = usdlightvol.bake(
            str(tmp / "ov.usda"), output=str(tmp / "ovs_lit.usda"), samples=64, probes=False, shadow_samples=64
        )
        report("samples/overlap, Spot and Panel with bakedShadows", tmp / "ovs_lit.usda", r.atlas_fill)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
