"""`usdlightvol bake --shadow-samples N --shadow-blur`: the baked-shadow mask options on the
command line, range-checked and documented, reaching BakeOptions."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd

import usdlightvol
from usdlightvol import cli
from usdlightvol.options import MAX_SAMPLES_PER_ROUND
from usdlightvol.store import vdb
from usdlightvol.store.shadowatlas import SHADOW_BLUR

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "samples" / "tworooms"))
import make_tworooms as tr  # noqa: E402


def test_help_documents_the_shadow_flags(capsys):
    with pytest.raises(SystemExit):
        cli.main(["bake", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--shadow-samples N" in text and f"1 to {MAX_SAMPLES_PER_ROUND}" in text
    assert "--shadow-blur" in text and "[1, 2, 1]" in text


@pytest.mark.parametrize(
    "value, needle",
    [
        ("0", "between 1 and"),
        (str(MAX_SAMPLES_PER_ROUND + 1), "between 1 and"),
        ("-3", "between 1 and"),
        ("many", "expected a whole number"),
    ],
)
def test_shadow_samples_is_range_checked(tmp_path, capsys, value, needle):
    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    before = src.read_bytes()
    code = cli.main(["bake", str(src), "--shadow-samples", value])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--shadow-samples" in err[0] and needle in err[0]
    assert src.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["tworooms.usda"]


def test_shadow_flags_reach_the_bake(tmp_path, capsys):
    """The CLI bake with --shadow-samples 16 --shadow-blur writes the same raw mask as the API
    with shadow_samples=16 (same seed), a different one from the default 512, and records the
    blur; the atlas holds the blurred mask."""
    from usdlightvol.store.shadowatlas import blur

    src = tmp_path / "tworooms.usda"
    tr.make(src, fill=False)
    assert (
        cli.main(
            [
                "bake",
                str(src),
                "-o",
                str(tmp_path / "cli.usda"),
                "--samples",
                "8",
                "--shadow-samples",
                "16",
                "--shadow-blur",
                "-q",
            ]
        )
        == 0
    )
    usdlightvol.bake(str(src), output=str(tmp_path / "api.usda"), samples=8, shadow_samples=16)
    usdlightvol.bake(str(src), output=str(tmp_path / "dflt.usda"), samples=8)
    mask = {k: vdb.read(str(tmp_path / f"{k}.TwoRooms_LightVolume.vdb")) for k in ("cli", "api", "dflt")}
    assert np.array_equal(mask["cli"]["shadow"][0][0], mask["api"]["shadow"][0][0])
    assert not np.array_equal(mask["cli"]["shadow"][0][0], mask["dflt"]["shadow"][0][0])
    # 16 rays: the standard error is about sqrt(512 / 16) ~ 5.7x the default's where it is lit partly
    se = {k: mask[k]["shadow"][0][1] for k in ("cli", "dflt")}
    assert se["cli"].mean() > 3 * se["dflt"].mean()
    stage = Usd.Stage.Open(str(tmp_path / "cli.usda"))
    vol = stage.GetPrimAtPath("/TwoRooms/LightVolume")
    assert vol.GetAttribute(SHADOW_BLUR).Get() is True
    assert (
        Usd.Stage.Open(str(tmp_path / "api.usda"))
        .GetPrimAtPath("/TwoRooms/LightVolume")
        .GetAttribute(SHADOW_BLUR)
        .Get()
        is False
    )
    res = mask["cli"]["shadow_resolution"]
    world = np.linalg.inv(np.array(vol.GetAttribute("lightVolume:worldToLocal").Get(), float).reshape(4, 4))
    k, j, i = np.meshgrid(*(np.arange(n) for n in res[::-1]), indexing="ij")
    p = ((np.stack([i.ravel(), j.ravel(), k.ravel()], 1) + 0.5) / np.array(res) - 0.5) @ world[:3, :3] + world[3, :3]
    L0, _ = usdlightvol.evaluate_sh(stage, p)
    stage_api = Usd.Stage.Open(str(tmp_path / "api.usda"))
    L0_raw, _ = usdlightvol.evaluate_sh(stage_api, p)
    raw = mask["cli"]["shadow"][0][0].astype(np.float64)
    ratio = np.divide(L0[:, 0], L0_raw[:, 0] / np.maximum(raw, 1e-3), out=np.zeros(len(p)), where=raw > 0.05)
    want = blur(raw[:, None], res)[:, 0]
    sel = raw > 0.05
    assert np.allclose(ratio[sel], want[sel], atol=5e-3)
