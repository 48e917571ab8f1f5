"""Adaptive sampling without bias (stopping.py) and continued low-discrepancy sequences
(sequence.py)."""

import numpy as np
import pytest

from tests.support.bench import cases
from usdlightvol.numeric.sequence import ProbeSequence
from usdlightvol.transport import stopping
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.transport.trace import Tracer


def _run(scene, vol, samples, **kw):
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), samples, seed=0)
    return integ.run(vol.centres_world() - scene.origin, vol.path, resolution=tuple(vol.resolution), **kw)


@pytest.mark.slow  # against a fixed bake of 65536 samples per probe
def test_adaptive_mean_on_a_rarely_seen_contributor_matches_a_fixed_bake():
    """The issue's case (a 10 cm source, --target-error 0.05), here a lit card that only rays
    that hit it find: many voxels' replicates all see nothing in the first round; the adaptive
    mean stays within 3% of a fixed-sample bake and of the analytic value."""
    scene, vol = cases.lit_card_scene()
    per_voxel = cases.card_l0(vol.centres_world())
    exact = per_voxel.mean()
    first = _run(scene, vol, 2048)
    assert np.mean((first.se_L0[:, 0] == 0) & (per_voxel > 0)) > 0.2  # the trap: zero spread, non-zero truth
    adaptive = _run(scene, vol, 2048, target_error=0.05, max_samples=64 * 2048)
    fixed = _run(scene, vol, 65536)
    a, f = adaptive.L0[:, 0].mean(), fixed.L0[:, 0].mean()
    assert a == pytest.approx(f, rel=0.03)
    assert a == pytest.approx(exact, rel=0.03) and f == pytest.approx(exact, rel=0.03)
    # no probe stopped while its neighbourhood had seen no spread (the decision never uses its own)
    dec = stopping.decision_error(adaptive.error(), adaptive.samples, np.ones(64, bool), tuple(vol.resolution))
    assert np.all(adaptive.samples[dec == 0] == 64 * 2048)
    assert adaptive.target_error == 0.05 and adaptive.baked == 64
    assert 0 <= adaptive.over_target <= 64


def test_missed_target_is_reported():
    scene, vol = cases.lit_card_scene()
    res = _run(scene, vol, 64, target_error=1e-4, max_samples=256)
    assert res.over_target == res.baked == 64 and res.missed_fraction == 1.0
    assert np.all(res.samples == 256)
    easy = _run(scene, vol, 64, target_error=1e6, max_samples=4096)
    dec = stopping.decision_error(easy.error(), easy.samples, np.ones(64, bool), tuple(vol.resolution))
    unknown = dec == 0  # no neighbour has seen any spread (all saw nothing): never stopped
    assert 0 < unknown.sum() < 64 and easy.over_target == unknown.sum()
    assert np.all(easy.samples[unknown] == 4096) and np.all(easy.samples >= stopping.MIN_ROUNDS * 64)
    assert np.mean(easy.samples[~unknown] < 4096) > 0.9  # the others stop once they saw something


def test_adaptive_bake_is_deterministic_for_a_seed_whatever_the_threads():
    scene, vol = cases.rare_emitter_scene()
    runs = []
    for threads in (1, 2):
        integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 256, seed=5, threads=threads)
        runs.append(
            integ.run(
                vol.centres_world() - scene.origin,
                vol.path,
                target_error=0.2,
                max_samples=2048,
                resolution=tuple(vol.resolution),
            )
        )
    assert np.array_equal(runs[0].L0, runs[1].L0) and np.array_equal(runs[0].samples, runs[1].samples)


def _smooth_integral_errors(continues, rounds=16, probes=256, m=32):
    """RMS error over probes of the mean of f(u) = (1 + cos(2 pi u0)) * u1^2 * 3 (exact 1)
    after each round, with the sequence continued or re-shifted each round."""
    seq = ProbeSequence(8, m, 2, seed=11, continues=continues)
    ids = np.arange(probes)
    total = np.zeros(probes)
    out = []
    for j in range(rounds):
        u = seq.numbers(ids, 0, j).reshape(probes, -1, 2)
        total += (3.0 * (1.0 + np.cos(2 * np.pi * u[..., 0])) * u[..., 1] ** 2).mean(axis=1)
        out.append(np.sqrt(np.mean((total / (j + 1) - 1.0) ** 2)))
    return np.array(out)


def test_continued_sequence_converges_faster_than_reshifting():
    cont, shift = _smooth_integral_errors(True), _smooth_integral_errors(False)
    assert cont[0] == pytest.approx(shift[0], rel=0.5)  # the same first round quality
    ratio = cont[-1] / shift[-1]  # 16 rounds = 4096 points per probe
    assert ratio < 0.25, ratio
    # re-shifting converges like 1/sqrt(rounds), continuing clearly faster
    assert shift[0] / shift[-1] == pytest.approx(4.0, rel=0.35)
    assert cont[0] / cont[-1] > 10.0


def test_sequence_numbers_are_uniform_and_probes_decorrelated():
    seq = ProbeSequence(8, 64, 3, seed=2)
    u = seq.numbers(np.arange(200), 1, 0)
    assert u.min() > 0 and u.max() < 1 and abs(u.mean() - 0.5) < 0.01
    a, b = seq.numbers(np.array([0]), 1, 0), seq.numbers(np.array([1]), 1, 0)
    assert not np.allclose(a, b)
    assert np.array_equal(seq.numbers(np.array([7]), 1, 3), seq.numbers(np.array([7]), 1, 3))
    # per probe, each replicate's 64 points of a dimension fall one per 1/64 stratum (net property kept)
    strata = np.floor(u.reshape(200, 8, 64, 3) * 64).astype(int)
    assert np.all(np.sort(strata, axis=2) == np.arange(64)[None, None, :, None])


def test_continued_rounds_beat_reshifted_rounds_in_a_bake():
    """A 1 m emitter over 64 voxels, 16 rounds of 64 samples: the RMS error against the
    analytic L0 with continued sequences is well under that of re-shifted rounds."""
    scene, vol = cases.rare_emitter_scene(half=0.5)
    exact = cases.emitter_l0(vol.centres_world(), n=256, half=0.5)
    err = {}
    for continues in (True, False):
        integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 64, seed=0)
        integ.sequence = ProbeSequence(
            integ.replicates, integ.per_replicate, integ.sequence.dims, 0, continues=continues
        )
        res = integ.run(vol.centres_world() - scene.origin, vol.path, target_error=0.0, max_samples=16 * 64)
        assert np.all(res.samples == 16 * 64)
        err[continues] = np.sqrt(np.mean((res.L0[:, 0] - exact) ** 2)) / exact.mean()
    assert err[True] / err[False] < 0.75, err
