"""Exact properties of the sampling maps that the chi-square tests of tests/test_sampling.py do not
see (a mirrored frame or a reflected disk sector is still uniform): definitions, edge points,
determinism and the absence of warnings.  Written to kill surviving mutants (docs/mutation.md)."""
import warnings

import numpy as np
import pytest

from usdlightvol import sampling


def _disk(a, b):
    """concentric_disk at square coordinates (a, b) in [-1, 1]^2."""
    return sampling.concentric_disk(np.column_stack([(np.asarray(a, float) + 1) / 2, (np.asarray(b, float) + 1) / 2]))


def test_concentric_disk_maps_square_edges_and_corners_to_the_circle():
    s = np.sqrt(0.5)
    pts = _disk([1, 0, -1, 0, 1, -1, -1, 1, 0.5], [0, 1, 0, -1, 1, 1, -1, -1, 0])
    expect = [[1, 0], [0, 1], [-1, 0], [0, -1], [s, s], [-s, s], [-s, -s], [s, -s], [0.5, 0]]
    assert np.allclose(pts, expect, atol=1e-12)


def test_concentric_disk_keeps_squares_concentric_and_is_continuous_on_the_diagonals():
    rng = np.random.default_rng(0)
    ab = rng.uniform(-1, 1, size=(2000, 2))
    p = _disk(ab[:, 0], ab[:, 1])
    assert np.allclose(np.linalg.norm(p, axis=1), np.abs(ab).max(axis=1), atol=1e-12)
    # angle within the sector: theta = pi/4 * b/a for |a| > |b| (a > 0), pi/2 - pi/4 * a/b above it
    a, b = 0.6, 0.3
    assert np.allclose(_disk([a], [b])[0], a * np.array([np.cos(np.pi / 4 * b / a), np.sin(np.pi / 4 * b / a)]))
    a, b = 0.3, 0.6
    t = np.pi / 2 - np.pi / 4 * a / b
    assert np.allclose(_disk([a], [b])[0], b * np.array([np.cos(t), np.sin(t)]))
    e = 1e-9
    for sa, sb in [(1, 1), (-1, 1), (-1, -1), (1, -1)]:
        near = _disk([sa * 0.7, sa * (0.7 - e)], [sb * (0.7 - e), sb * 0.7])
        assert np.linalg.norm(near[0] - near[1]) < 1e-6


def test_concentric_disk_centre_and_axes_are_finite_and_silent():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = _disk([0.0, 0.0, 0.4], [0.0, -0.4, 0.0])
    assert np.array_equal(p[0], [0.0, 0.0]) and np.allclose(p[1], [0.0, -0.4]) and np.allclose(p[2], [0.4, 0.0])


@pytest.mark.parametrize("v", [(1e-7, 2e-7, 1), (3e-8, -1e-8, 1), (1e-7, 2e-7, -1), (3e-8, -1e-8, -1),
                               (0.6, 0.8, 1e-3), (0.6, -0.8, -1e-3), (0, 0, 1), (0, 0, -1)])
def test_orthonormal_basis_is_right_handed_and_accurate_near_the_poles(v):
    n = np.array([v], float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)             # unit to rounding, as callers pass them
    t, b = sampling.orthonormal_basis(n)
    frame = np.stack([t[0], b[0], n[0]])
    assert np.allclose(frame @ frame.T, np.eye(3), atol=1e-9)
    assert np.allclose(np.cross(t[0], b[0]), n[0], atol=1e-9)


def test_to_world_sends_the_local_axes_to_the_right_handed_frame():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    x = sampling.to_world(np.tile([1.0, 0, 0], (50, 1)), n)
    y = sampling.to_world(np.tile([0, 1.0, 0], (50, 1)), n)
    z = sampling.to_world(np.tile([0, 0, 1.0], (50, 1)), n)
    assert np.allclose(z, n) and np.allclose(np.cross(x, y), n)
    local = rng.normal(size=(50, 3))
    assert np.allclose(sampling.to_world(local, n), local[:, :1] * x + local[:, 1:2] * y + local[:, 2:] * z)


def test_sobol_table_is_scrambled_and_seeded():
    a = sampling.sobol_table(100, 3, seed=7)
    assert a.shape == (100, 3) and np.array_equal(a, sampling.sobol_table(100, 3, seed=7))
    assert not np.array_equal(a, sampling.sobol_table(100, 3, seed=8))
    assert np.all(a > 0) and np.all(a < 1)                    # unscrambled Sobol starts at 0
    assert sampling.sobol_table(1, 2, 3).shape == (1, 2) and sampling.sobol_table(0, 2, 3).shape == (0, 2)
    # a power of two of scrambled Sobol points stratifies each axis exactly
    assert np.array_equal(np.sort(np.floor(sampling.sobol_table(64, 2, 5) * 64), axis=0),
                          np.tile(np.arange(64.0)[:, None], (1, 2)))


def test_shifted_adds_each_groups_offset_modulo_one():
    table = np.array([[0.1, 0.5], [0.7, 0.95]])
    shifts = np.array([[0.2, 0.3], [0.5, 0.0]])
    out = sampling.shifted(table, shifts)
    assert np.allclose(out, [[0.3, 0.8], [0.9, 0.25], [0.6, 0.5], [0.2, 0.95]])
