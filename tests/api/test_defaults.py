"""Default bake settings: adaptive to an estimated 1 % per volume; --samples N is a fixed count."""

from __future__ import annotations

import numpy as np
from pxr import UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, place, volume
from usdlightvol import options
from usdlightvol.store import vdb


def _room(tmp_path):
    st = new_stage(str(tmp_path / "room.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/W", (0.5, 0.5, 0.5)))
    lamp = place(UsdLux.SphereLight.Define(st, "/Lamp"), translate=(0, 1.0, 0))
    lamp.CreateRadiusAttr(0.3)
    lamp.CreateIntensityAttr(5.0)
    volume(st, "/Vol", size=(2, 2, 2), resolution=(3, 3, 3))
    st.GetRootLayer().Save()
    return str(tmp_path / "room.usda")


def test_default_bake_samples_until_one_percent(tmp_path):
    result = usdlightvol.bake(_room(tmp_path), output=str(tmp_path / "a.usda"))
    v = result.volumes[0]
    g = vdb.read(v.vdb_file)
    per_voxel = np.maximum(g["stderr"].max(axis=1), g["stderrL1"].max(axis=1)) / float(np.mean(g["L0"]))
    assert v.samples >= 2 * options.DEFAULT_ROUND_SAMPLES  # adaptive: at least two rounds
    assert v.samples <= options.DEFAULT_MAX_SAMPLES
    assert max(v.error_L0, v.error_L1) <= options.DEFAULT_TARGET_ERROR  # the volume's estimate
    assert np.median(per_voxel) <= 2 * options.DEFAULT_TARGET_ERROR
    assert not [w for w in result.warnings if "target error" in w]


def test_samples_option_is_a_fixed_count(tmp_path):
    result = usdlightvol.bake(_room(tmp_path), output=str(tmp_path / "b.usda"), samples=64)
    assert result.volumes[0].samples == 64
    assert result.samples == 64
