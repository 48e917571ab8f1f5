"""Adaptive sampling (--target-error) against the truth: a fixed-sample bake of the same room with
~10x more samples per probe than the adaptive one, on another seed.  The adaptive mean must be
that close to it, its reported standard errors must be honest (z-scores of the difference of
order 1, no bias from stopping early), and it must beat the fixed bake it started from."""

import numpy as np
import pytest
from pxr import UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from tests.support.stats import mean_within_sigmas, rms, z_scores
from usdlightvol.store import vdb

pytestmark = pytest.mark.slow  # a truth bake at ~10x the adaptive samples

TARGET = 0.05
TRUTH_SAMPLES = 8192


def _room(path):
    st = new_stage(str(path), mpu=1.0)
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
    cube(st, "/World/Block", centre=(0.8, -1.5, 0.3), size=1.0, mat=material(st, "/World/R", (0.8, 0.2, 0.2)))
    light = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(light).SetTranslate((0, 1.5, 0))
    light.CreateRadiusAttr(0.2)
    light.CreateIntensityAttr(20.0)
    volume(st, "/World/Vol", size=(3.8, 3.8, 3.8), resolution=(5, 4, 3))
    st.GetRootLayer().Save()
    return path


def _grids(src, out, **kw):
    r = usdlightvol.bake(str(src), output=str(out), **kw)
    return r.volumes[0], vdb.read(r.volumes[0].vdb_file)


@pytest.fixture(scope="module")
def bakes(tmp_path_factory):
    d = tmp_path_factory.mktemp("adaptive")
    src = _room(d / "room.usda")
    return {
        "truth": _grids(src, d / "t.usda", samples=TRUTH_SAMPLES, seed=11),
        "fixed": _grids(src, d / "f.usda", samples=32, seed=5),
        "adaptive": _grids(src, d / "a.usda", samples=32, seed=5, target_error=TARGET),
    }


def _rel_rms(a, truth, valid):
    """RMS over valid voxels and channels of (a - truth), relative to the mean true L0."""
    scale = truth["L0"][valid].mean()
    return (
        np.sqrt(np.mean((a["L0"][valid] - truth["L0"][valid]) ** 2)) / scale,
        np.sqrt(np.mean((a["L1"][valid] - truth["L1"][valid]) ** 2)) / scale,
    )


def test_adaptive_mean_is_within_the_target_of_the_truth(bakes):
    (_, truth), (_, fixed), (stats, adaptive) = bakes["truth"], bakes["fixed"], bakes["adaptive"]
    valid = truth["validity"] > 0.5
    assert valid.sum() >= 40 and np.array_equal(valid, adaptive["validity"] > 0.5)
    assert TRUTH_SAMPLES > 5 * stats.samples > 5 * 32  # truth is much better sampled
    e0, e1 = _rel_rms(adaptive, truth, valid)
    f0, f1 = _rel_rms(fixed, truth, valid)
    # the truth's own error is ~sqrt(samples / TRUTH_SAMPLES) of the adaptive one: a small share
    assert e0 < 1.3 * TARGET and e1 < 1.3 * TARGET
    assert e0 < 0.5 * f0 and e1 < 0.5 * f1


def test_adaptive_standard_errors_are_honest(bakes):
    (_, truth), (_, adaptive) = bakes["truth"], bakes["adaptive"]
    valid = truth["validity"] > 0.5
    z = z_scores(adaptive["L0"][valid], truth["L0"][valid], adaptive["stderr"][valid], truth["stderr"][valid])
    assert 0.5 < rms(z) < 1.6  # honest error bars
    # no bias from stopping early: a voxel's three channels share its paths, so average them
    # first, and compare the mean over voxels with 4 of its sigmas, taken from the z-scores'
    # own spread (the bound above lets it reach 1.6: at unit variance an error bar 1.5x too
    # small would read as a bias)
    zv = z.mean(axis=1)
    assert mean_within_sigmas(zv / max(1.0, rms(zv)), 4.0)
