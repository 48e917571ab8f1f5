"""`usdlightvol pack`: re-packing the atlas from the VDBs (colour correction, dering, fill)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Usd

import usdlightvol
from tests.support.runtime_scenes import baked_overlap, room_points
from usdlightvol import cli
from usdlightvol.pipeline import repack
from usdlightvol.runtime.evaluate import runtime_lights
from usdlightvol.runtime.pointlights import irradiance
from usdlightvol.store import atlas as atlas_io
from usdlightvol.store import pack
from usdlightvol.usd import schema


@pytest.fixture()
def baked(tmp_path_factory, tmp_path):
    src = baked_overlap(tmp_path_factory.mktemp("overlap"), moved=False)
    for f in src.parent.iterdir():  # a private copy: these tests re-author it
        shutil.copy2(f, tmp_path / f.name)
    return tmp_path / src.name


def _run(*argv, capsys):
    code = cli.main(list(argv))
    return code, capsys.readouterr()


def _vdb_bytes(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.vdb"))}


def test_pack_applies_exposure_and_keeps_the_vdbs_raw(baked, capsys):
    pts, n = room_points(2000)
    before = usdlightvol.evaluate(str(baked), pts, n)
    vdbs = _vdb_bytes(baked.parent)
    stage = Usd.Stage.Open(str(baked))
    for path in ("/Overlap/Room", "/Overlap/Detail", "/Overlap/Glow", "/Overlap/Crate/Volume"):
        stage.GetPrimAtPath(path).GetAttribute(schema.EXPOSURE).Set(1.0)
    stage.GetRootLayer().Save()
    code, out = _run("pack", str(baked), "--json", capsys=capsys)
    assert code == 0, out.err
    result = json.loads(out.out)
    assert 0.7 < result["fill_ratio"] <= 1.0
    after = usdlightvol.evaluate(str(baked), pts, n)
    lights = irradiance(runtime_lights(Usd.Stage.Open(str(baked))), pts, n)  # not colour-corrected
    assert np.allclose(after - lights, 2 * (before - lights), rtol=2e-3, atol=2e-3 * np.abs(before).mean())
    assert _vdb_bytes(baked.parent) == vdbs  # grids stay raw


def test_dering_keeps_every_evaluation_non_negative(baked, capsys):
    pts, n = room_points(5000, seed=4)
    raw = usdlightvol.evaluate(str(baked), pts, n)
    assert (raw < -1e-4).any()  # the raw data rings somewhere
    stage = Usd.Stage.Open(str(baked))
    for lt in ("/Overlap/Lights/Spot", "/Overlap/Lights/Panel"):  # volumes only: lights never ring
        stage.GetPrimAtPath(lt).SetActive(False)
    stage.GetRootLayer().Save()
    assert (usdlightvol.evaluate(str(baked), pts, n) < -1e-4).any()
    code, out = _run("pack", str(baked), "--dering", capsys=capsys)
    assert code == 0, out.err
    assert "dering vrc" in out.out
    values = usdlightvol.evaluate(str(baked), pts, n)
    assert values.min() >= -1e-3 * np.abs(values).mean()  # half-float rounding only
    # an authored lightVolume:dering = none wins over --dering
    stage = Usd.Stage.Open(str(baked))
    stage.GetPrimAtPath("/Overlap/Room").GetAttribute(schema.DERING).Set("none")
    stage.GetRootLayer().Save()
    code, out = _run("pack", str(baked), "--json", capsys=capsys)
    vols = {v["path"]: v["dering"] for v in json.loads(out.out)["volumes"]}
    assert vols["/Overlap/Room"] == "none"


def test_fill_ratio_is_island_texels_over_atlas_texels():
    sizes = [(12, 9, 12), (6, 6, 6), (6, 3, 6), (5, 7, 3)]
    rng = np.random.default_rng(0)
    items = [
        (f"/V{i}", r, rng.uniform(size=(int(np.prod(r)), 3)), rng.normal(size=(int(np.prod(r)), 3, 3)))
        for i, r in enumerate(sizes)
    ]
    at = atlas_io.build(items)
    padded = sum(3 * (r[0] + 2) * (r[1] + 2) * (r[2] + 2) for r in sizes)
    assert at.island_voxels == padded
    assert at.fill_ratio == pytest.approx(padded / np.prod(at.image.shape[:3]))
    assert at.fill_ratio > 0.7


def test_pack_errors_are_one_line(tmp_path, capsys):
    stage = Usd.Stage.CreateNew(str(tmp_path / "empty.usda"))
    stage.GetRootLayer().Save()
    code, out = _run("pack", str(tmp_path / "empty.usda"), capsys=capsys)
    assert code == 1 and "no baked light volumes" in out.err and len(out.err.strip().splitlines()) == 1
    code, out = _run("pack", str(tmp_path / "missing.usda"), "--json", capsys=capsys)
    assert code == 1 and json.loads(out.out)["exit_code"] == 1


def test_dering_token_rules():
    assert pack.dering_token({schema.DERING: "none"}, True) == "none"
    assert pack.dering_token({schema.DERING: None}, True) == "vrc"
    assert pack.dering_token({schema.DERING: None}, None, "vrc") == "vrc"
    assert pack.dering_token({schema.DERING: None}, None, None) == "none"


def test_bake_reports_the_fill_ratio(tmp_path):
    from tests.support.bench import cases

    cases.sample_maker("make_overlap").make(tmp_path / "o.usda")
    result = usdlightvol.bake(str(tmp_path / "o.usda"), output=str(tmp_path / "lit.usda"), samples=8, probes=False)
    image = atlas_io.read(result.atlas_file)
    padded = sum(3 * int(np.prod(np.array(v.resolution) + 2)) for v in result.volumes)
    assert result.atlas_fill == pytest.approx(padded / np.prod(image.shape[:3]))
    assert result.atlas_fill > 0.75
    assert repack.pack(tmp_path / "lit.usda").fill_ratio == pytest.approx(result.atlas_fill)


def test_mask_islands_are_packed_with_the_sh_islands():
    """shadowatlas.add_islands: one packing of the SH islands and the mask islands; every
    island's texels are where its UVW bounds say, and the fill ratio is at least that of packing
    the SH atlas as one block with the masks."""
    from usdlightvol.store import shadowatlas

    rng = np.random.default_rng(3)
    sizes = [(12, 9, 12), (6, 6, 6), (5, 7, 3)]
    items = [
        (f"/V{i}", r, rng.uniform(size=(int(np.prod(r)), 3)), rng.normal(size=(int(np.prod(r)), 3, 3)))
        for i, r in enumerate(sizes)
    ]
    sh_only = atlas_io.build(items)
    masks = [((24, 18, 24), rng.uniform(size=(24 * 18 * 24, 4))), ((3, 3, 3), rng.uniform(size=(27, 4)))]
    at, mask_uvw = shadowatlas.add_islands(sh_only, masks)
    for old, new in zip(sh_only.entries, at.entries):
        for e_old, e_new in zip(old, new):
            assert np.array_equal(shadowatlas.island(at.image, e_new), shadowatlas.island(sh_only.image, e_old))
    for (res, values), entry in zip(masks, mask_uvw):
        got = shadowatlas.island(at.image, entry)
        assert np.array_equal(got, values.astype(np.float16).astype(np.float32))
        assert np.allclose(entry[1] * np.array(at.image.shape[2::-1]), res)
    padded = sum(3 * int(np.prod(np.array(r) + 2)) for r in sizes) + sum(
        int(np.prod(np.array(r) + 2)) for r, _ in masks
    )
    assert at.island_voxels == padded
    assert at.fill_ratio == pytest.approx(padded / np.prod(at.image.shape[:3]))
    D, H, W, _ = sh_only.image.shape
    _, block = atlas_io.pack([np.array([W, H, D])] + [np.array(r) + 2 for r, _ in masks])
    block_fill = padded / np.prod(block)
    print(f"fill ratio: one packing {at.fill_ratio:.3f}, SH atlas as one block {block_fill:.3f}")
    assert at.fill_ratio >= block_fill
