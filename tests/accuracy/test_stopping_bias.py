"""Bake to a target error where light arrives by rare paths (issue 23, item 2): the volume's mean
over 16 seeds agrees with a fixed-count reference (the mean of 8 seeds) within three standard errors.  With the rule
that read each voxel's own error it came out 5.25% +- 0.41% low at a target of 0.25."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.support.bench import load

stopping_bias = load("stopping_bias")  # bench/stopping_bias.py: the rare-path room


@pytest.mark.slow  # ~1 min: 8 references of 4096 samples and 16 adaptive bakes of 216 voxels
def test_a_bake_to_a_target_error_is_not_biased_low_by_rare_paths():
    with tempfile.TemporaryDirectory() as tmp:
        src = stopping_bias.rare_room(Path(tmp))
        # the reference over 8 seeds: one bake freezes one radiance cache's noise into every
        # voxel (its volume mean scatters ~1.8% between seeds; bench/stopping_bias.py)
        refs = np.array([stopping_bias.bake_mean(src, samples=4096, seed=999 + s)[0] for s in range(8)])
        ref, ref_se = refs.mean(), refs.std(ddof=1) / np.sqrt(len(refs))
        means = np.array([stopping_bias.bake_mean(src, samples=16, seed=s, target_error=0.25)[0] for s in range(16)])
    rel = means / ref - 1.0
    se = np.hypot(rel.std(ddof=1) / np.sqrt(len(rel)), ref_se / ref)
    assert abs(rel.mean()) < 3.0 * se and abs(rel.mean()) < 0.025, (rel.mean(), se)
