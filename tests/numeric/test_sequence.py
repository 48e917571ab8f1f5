"""Exact checks of sequence.py found missing by mutation testing: the splitmix64 finaliser
against its published outputs, the blocks against scipy's own Sobol sequence, the numbers as
cell centres of the shifted points, and the shifts' dependence on what they hash."""

import warnings

import numpy as np
import pytest
from scipy.stats import qmc

from usdlightvol.numeric import sequence
from usdlightvol.numeric.sequence import ProbeSequence

GOLDEN = 0x9E3779B97F4A7C15
MASK64 = (1 << 64) - 1


def _splitmix64_finaliser(z: int) -> int:
    """Vigna's splitmix64 output function on Python ints (mod 2^64)."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
    return z ^ (z >> 31)


def test_mix_is_splitmix64():
    # the first two outputs of splitmix64 seeded with 0 (the published reference values)
    states = np.array([GOLDEN, (2 * GOLDEN) & MASK64], np.uint64)
    assert [int(v) for v in sequence._mix(states)] == [0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4]
    values = [0, 1, 2**30 - 1, 2**31 + 7, 2**63 + 5, MASK64] + [
        int(v) for v in np.random.default_rng(0).integers(0, 2**63, 200, dtype=np.uint64) * np.uint64(2)
    ]
    assert [int(v) for v in sequence._mix(np.array(values, np.uint64))] == [_splitmix64_finaliser(v) for v in values]
    # plain Python ints (converted to uint64) and a uint64 scalar, without overflow warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [int(v) for v in sequence._mix([3, 12345])] == [_splitmix64_finaliser(3), _splitmix64_finaliser(12345)]
        assert int(sequence._mix(np.uint64(2**63 + 5))) == _splitmix64_finaliser(2**63 + 5)


@pytest.mark.parametrize("m", [4, 5])
def test_blocks_are_consecutive_points_of_each_replicates_scrambled_sobol_sequence(m):
    """Block j holds points [j m, (j + 1) m) of every replicate's sequence, on the 2^-30 grid
    (m = 5 is not a power of two: scipy's balance warning is silenced, nothing else changes)."""
    seq = ProbeSequence(3, m, 2, seed=7)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        late = seq.block(2)  # asked out of order: blocks 0 and 1 are made first
        first = seq.block(0)
    for r in range(3):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            ref = qmc.Sobol(2, scramble=True, seed=np.random.default_rng([7, 0x50B0, r])).random(3 * m)
        expect = np.rint(ref * 2.0**30).astype(np.uint32)
        assert np.array_equal(first[r], expect[:m]) and np.array_equal(late[r], expect[2 * m :])
    # the same seed gives the same sequence; another seed another one
    assert np.array_equal(ProbeSequence(3, m, 2, seed=7).block(1), seq.block(1))
    assert not np.array_equal(ProbeSequence(3, m, 2, seed=8).block(0), first)


def test_numbers_are_the_cell_centres_of_the_shifted_points():
    k, m, dims = 2, 4, 3
    probes = np.array([5, 0, 9])
    for continues in (True, False):
        seq = ProbeSequence(k, m, dims, seed=3, continues=continues)
        for j in (0, 1, 2):
            u = seq.numbers(probes, 4, j)
            assert u.shape == (len(probes) * k * m, dims)
            cells = u * 2.0**30 - 0.5  # exact: the numbers are (integer + 0.5) / 2^30
            assert np.array_equal(cells, np.floor(cells)) and cells.min() >= 0 and cells.max() < 2**30
            shift = seq.shifts(probes, 4, j)  # (V, K, D)
            # a continued sequence uses block j in round j; the older scheme the first block, re-shifted
            pts = seq.block(j if continues else 0)  # (K, M, D)
            expect = pts[None] ^ shift[:, :, None, :]  # ordered probe, replicate, point
            assert np.array_equal(cells.astype(np.uint32), expect.reshape(-1, dims))


def test_continuing_is_the_default():
    assert ProbeSequence(2, 4, 2, seed=0).continues is True


def test_shifts_are_30_bit_hashes_of_everything_they_depend_on():
    k, dims = 8, 3
    probes = np.arange(200)
    seq = ProbeSequence(k, 4, dims, seed=1)
    s = seq.shifts(probes, 0)
    assert s.shape == (200, k, dims) and s.dtype == np.uint32 and int(s.max()) < 2**30
    assert int(s.max()) >= 2**29  # all 30 bits used
    # every (probe, replicate, dimension) gets its own shift (4800 values out of 2^30)
    assert len(np.unique(s)) == s.size
    # fixed across rounds when the sequence continues
    assert np.array_equal(seq.shifts(probes, 0, 3), s)
    # they depend on the seed (its low 32 bits), the volume and (not continued) the round
    assert not np.any(ProbeSequence(k, 4, dims, seed=2).shifts(probes, 0) == s)
    assert np.array_equal(ProbeSequence(k, 4, dims, seed=1 + 2**32).shifts(probes, 0), s)
    others = [seq.shifts(probes, v) for v in (1, 2, 3)]
    assert not any(np.any(o == s) for o in others)
    old = ProbeSequence(k, 4, dims, seed=1, continues=False)
    rounds = [old.shifts(probes, 0, j) for j in range(3)]
    assert np.array_equal(old.shifts(probes, 0), rounds[0])  # round 0 is the default
    assert not np.any(rounds[0] == rounds[1]) and not np.any(rounds[1] == rounds[2])
    assert not np.any(rounds[0] == s)


def test_shifts_of_volume_zero_and_round_zero_raise_no_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ProbeSequence(2, 4, 2, seed=0).shifts(np.array([0, 1]), 0)
        ProbeSequence(2, 4, 2, seed=0, continues=False).shifts(np.array([0, 1]), 0, 0)
