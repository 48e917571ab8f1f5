"""Worker processes (engines.ProcessEngine): a bake on two forked processes gives bit-identical
results to one on one thread, counts every ray, and stops cleanly when cancelled."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest
from pxr import UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, place, volume
from usdlightvol.errors import BakeCancelled
from usdlightvol.pipeline import engines, workunits
from usdlightvol.store import vdb
from usdlightvol.transport import integrator as integrate

pytestmark = pytest.mark.skipif(not engines.can_fork(), reason="no fork() here")


@pytest.fixture
def small_units(monkeypatch):
    """Small blocks and units so that a small bake has several units; processes for any size."""
    monkeypatch.setattr(integrate, "PATHS_PER_CHUNK", 1024)
    monkeypatch.setattr(engines, "MIN_PROCESS_PATHS", 0)
    calls = []
    trace = engines.ProcessEngine.trace

    def spy(self, units, *a, **k):
        calls.append(len(units))
        return trace(self, units, *a, **k)

    monkeypatch.setattr(engines.ProcessEngine, "trace", spy)
    return calls


def _stage(tmp_path, name="s.usda"):
    st = new_stage(str(tmp_path / name))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.6, 0.5, 0.4)))
    light = UsdLux.SphereLight.Define(st, "/L")
    light.CreateRadiusAttr(0.2)
    light.CreateIntensityAttr(20.0)
    place(light, (0.5, 1.2, -0.3))
    volume(st, "/Vol", size=(3, 3, 3), resolution=(6, 5, 4))
    st.GetRootLayer().Save()
    return tmp_path / name


def _grids(result):
    return vdb.read(result.volumes[0].vdb_file)


def test_two_processes_match_one_thread_bit_for_bit(tmp_path, small_units):
    src = _stage(tmp_path)
    one = usdlightvol.bake(str(src), output=str(tmp_path / "one.usda"), samples=64, threads=1)
    assert small_units == []  # one worker: this process
    two = usdlightvol.bake(str(src), output=str(tmp_path / "two.usda"), samples=64, threads=2)
    assert len(small_units) == 1 and small_units[0] >= 4  # several units, on processes
    a, b = _grids(one), _grids(two)
    for key in ("L0", "L1", "stderr", "stderrL1", "validity"):
        np.testing.assert_array_equal(a[key], b[key])
    assert two.rays == one.rays > 0
    assert two.cache.lookups == one.cache.lookups and one.cache.lookups[0] > 0  # the children's lookups counted
    assert np.all(np.isfinite(a["L0"])) and a["L0"].mean() > 0


def test_cancel_during_a_process_bake_writes_nothing(tmp_path, small_units):
    src = _stage(tmp_path)
    names = sorted(os.listdir(tmp_path))
    cancel = threading.Event()
    seen = []

    def progress(fraction, status):
        seen.append(status)
        if status.startswith("tracing"):
            cancel.set()

    with pytest.raises(BakeCancelled):
        usdlightvol.bake(
            str(src), output=str(tmp_path / "o.usda"), samples=4096, threads=2, progress=progress, cancel=cancel
        )
    assert small_units and sorted(os.listdir(tmp_path)) == names


def test_unit_paths_balance_the_workers():
    eng = engines.ProcessEngine(None, np.zeros(3), 2)
    assert eng.unit_paths(1 << 30) == workunits.UNIT_PATHS
    assert eng.unit_paths(8 << 20) == (8 << 20) // (engines.UNITS_PER_WORKER * 2)
    assert eng.unit_paths(10) == integrate.PATHS_PER_CHUNK
    vols = [type("V", (), {"voxel_count": 1000})()]
    assert engines.use_processes(2, vols, 2048, False) == engines.can_fork()
    assert not engines.use_processes(1, vols, 2048, False)
    assert not engines.use_processes(2, vols, 2048, True)  # one adaptive volume: threads
    assert not engines.use_processes(2, vols, 16, False)  # too little work to fork for


def test_adaptive_rounds_on_processes_match_threads_bit_for_bit(tmp_path, small_units, monkeypatch):
    src = _stage(tmp_path)
    made = []
    init = engines.RoundPool.__init__

    def spy(self, *a, **k):
        made.append(1)
        init(self, *a, **k)

    monkeypatch.setattr(engines.RoundPool, "__init__", spy)
    opts = dict(samples=32, target_error=0.03, max_samples=256)
    one = usdlightvol.bake(str(src), output=str(tmp_path / "one.usda"), threads=1, **opts)
    assert made == []
    two = usdlightvol.bake(str(src), output=str(tmp_path / "two.usda"), threads=2, **opts)
    assert made == [1] and small_units == []  # one adaptive volume: its rounds' chunks on the pool
    a, b = _grids(one), _grids(two)
    for key in ("L0", "L1", "stderr", "stderrL1"):
        np.testing.assert_array_equal(a[key], b[key])
    assert two.rays == one.rays > 0
    assert two.cache.lookups == one.cache.lookups and one.cache.lookups[0] > 0
    assert one.volumes[0].samples > 32  # more than one round ran
