"""Bake to a target error where light arrives by rare paths (issue 23, item 2): the volume's mean
over 16 seeds agrees with a fixed-count reference within three standard errors.  With the rule
that read each voxel's own error it came out 5.25% +- 0.41% low at a target of 0.25."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.support.bench import load

stopping_bias = load("stopping_bias")  # bench/stopping_bias.py: the rare-path room


@pytest.mark.slow  # ~1 min: a 4096-sample reference and 16 adaptive bakes of 216 voxels
def test_a_bake_to_a_target_error_is_not_biased_low_by_rare_paths():
    with tempfile.TemporaryDirectory() as tmp:
        src = stopping_bias.rare_room(Path(tmp))
        ref, ref_se, _, _ = stopping_bias.bake_mean(src, samples=4096, seed=999)
        means = np.array([stopping_bias.bake_mean(src, samples=16, seed=s, target_error=0.25)[0] for s in range(16)])
    rel = means / ref - 1.0
    se = np.hypot(rel.std(ddof=1) / np.sqrt(len(rel)), ref_se / ref)
    assert abs(rel.mean()) < 3.0 * se and abs(rel.mean()) < 0.025, (rel.mean(), se)
