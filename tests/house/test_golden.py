"""The bundled samples bake to the bytes recorded last for this platform (tests/support/
golden.json and golden.<cpu>.json: before the restructuring, and again when the numbers changed
by design, as golden.py says): VDB grids, atlas texels and authored attributes, at a fixed seed
and sample count.  On a platform (library versions, CPU class) with no record, bit-identity is
not promised: there the mean L0 must agree with golden.json's within four estimated standard
errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.support import golden

FIRST = json.loads(golden.GOLDEN.read_text())


def _check(key: str) -> None:
    sample, overrides = golden.CASES[key]
    now = golden.fingerprint(sample, **overrides)
    here = golden.recorded_for(golden.platform())
    if here is None:
        was = FIRST[key]
        for path, mean in was["mean_L0"].items():
            se = max(was["error_L0"][path], now["error_L0"][path]) * float(np.mean(mean))
            assert np.allclose(now["mean_L0"][path], mean, atol=4 * se + 1e-9), path
        pytest.skip(f"bit-identity recorded on {FIRST['platform']}, not {golden.platform()}: means agree")
    was = here[key]
    diff = golden.compare(was, now)
    assert not diff["different"], diff


@pytest.mark.parametrize("key", ["cornell", "cornell-2workers"])
def test_bakes_are_bit_identical_to_the_recorded_ones(key):
    _check(key)


@pytest.mark.slow
@pytest.mark.parametrize("key", [k for k in golden.CASES if k not in ("cornell", "cornell-2workers")])
def test_every_recorded_bake_is_bit_identical(key):
    _check(key)
