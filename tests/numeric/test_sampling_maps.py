"""Exact properties of the sampling maps that the chi-square tests of tests/numeric/test_sampling.py do not
see (a mirrored frame or a reflected disk sector is still uniform): definitions, edge points,
determinism and the absence of warnings.  Written to kill surviving mutants (docs/mutation.md)."""

import warnings

import numpy as np
import pytest

from tests.support import numpy_oracle as oracle
from usdlightvol.numeric import sampling


@pytest.fixture
def path():
    """Distribution2D.sample has one code path, the compiled kernel."""
    return True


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


@pytest.mark.parametrize(
    "v",
    [
        (1e-7, 2e-7, 1),
        (3e-8, -1e-8, 1),
        (1e-7, 2e-7, -1),
        (3e-8, -1e-8, -1),
        (0.6, 0.8, 1e-3),
        (0.6, -0.8, -1e-3),
        (0, 0, 1),
        (0, 0, -1),
    ],
)
def test_orthonormal_basis_is_right_handed_and_accurate_near_the_poles(v):
    n = np.array([v], float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)  # unit to rounding, as callers pass them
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
    assert np.all(a > 0) and np.all(a < 1)  # unscrambled Sobol starts at 0
    assert sampling.sobol_table(1, 2, 3).shape == (1, 2) and sampling.sobol_table(0, 2, 3).shape == (0, 2)
    # a power of two of scrambled Sobol points stratifies each axis exactly
    assert np.array_equal(
        np.sort(np.floor(sampling.sobol_table(64, 2, 5) * 64), axis=0), np.tile(np.arange(64.0)[:, None], (1, 2))
    )


def test_shifted_adds_each_groups_offset_modulo_one():
    table = np.array([[0.1, 0.5], [0.7, 0.95]])
    shifts = np.array([[0.2, 0.3], [0.5, 0.0]])
    out = sampling.shifted(table, shifts)
    assert np.allclose(out, [[0.3, 0.8], [0.9, 0.25], [0.6, 0.5], [0.2, 0.95]])


# ---------------------------------------------------------------------------------------------
# The piecewise-constant distributions (dome texels, emitter powers) and the MIS weight


def test_power_heuristic_is_silent_for_extreme_pdfs():
    """Delta techniques (inf) and pdf ratios past the float range give their limits without a
    numpy warning (the integrator runs with warnings as errors in tests)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w = sampling.power_heuristic(np.array([1e-200, 1e200, np.inf]), np.array([1e200, 1e-200, np.inf]))
    assert w[0] == 0.0 and w[1] == 1.0  # r = 1e400 -> inf; r = 1e-400 -> 0


def test_distribution2d_inverts_its_cdf_exactly(path):
    """Row sums below 1 and non-dyadic weights: the marginal picks the row, the row's own cdf
    (normalised by the row sum) the column, and u is remapped linearly within the texel."""
    w = np.array([[0.1, 0.3], [0.0, 0.0], [0.2, 0.2]])  # rows 0.4, 0, 0.4 of total 0.8
    d = sampling.Distribution2D(w)
    # marginal: rows 0 and 2 each 1/2; row 0's columns 1/4, 3/4; row 2's columns 1/2, 1/2
    u = np.array([[0.2, 0.3], [0.5, 0.3], [0.25, 0.75], [0.9, 0.9]])
    xy, dens = d.sample(u)
    vy = [0.3 / 0.5, 0.3 / 0.5, (0.75 - 0.5) / 0.5, (0.9 - 0.5) / 0.5]
    expect = np.array(
        [
            [(0 + 0.2 / 0.25) / 2, (0 + vy[0]) / 3],
            [(1 + (0.5 - 0.25) / 0.75) / 2, (0 + vy[1]) / 3],
            [(0 + 0.25 / 0.5) / 2, (2 + vy[2]) / 3],
            [(1 + (0.9 - 0.5) / 0.5) / 2, (2 + vy[3]) / 3],
        ]
    )
    assert np.allclose(xy, expect, rtol=0, atol=1e-14)
    # density per unit (u, v) area: w / total * (H * W)
    assert np.allclose(dens, np.array([0.1, 0.3, 0.2, 0.2]) / 0.8 * 6, rtol=1e-14)


def test_distribution2d_of_zero_weights_is_uniform(path):
    d = sampling.Distribution2D(np.zeros((2, 4)))
    u = np.array([[0.3, 0.6], [0.0, 0.0], [0.999, 0.2]])
    xy, dens = d.sample(u)
    assert np.allclose(xy, u, rtol=0, atol=1e-14) and np.all(dens == 1.0)
    assert np.all(d.pdf(u) == 1.0)


def test_distribution2d_a_zero_row_is_silent(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = sampling.Distribution2D(np.array([[1.0, 3.0], [0.0, 0.0]]))
        xy, dens = d.sample(np.array([[0.25, 0.5], [0.1, 0.9]]))
    assert np.array_equal(d.cond_pmf, [[0.25, 0.75], [0.5, 0.5]])
    assert np.allclose(xy, [[0.5, 0.25], [0.1 / 0.25 / 2, 0.45]], rtol=0, atol=1e-15)
    assert np.array_equal(dens, [3.0, 1.0])


def d_cdf_before_last(row):
    """The row cdf's second-to-last entry, as Distribution2D computes it (row sum, then cumsum)."""
    return np.cumsum(row / row.sum())[-2]


def test_distribution2d_sample_lands_on_its_bin_at_every_boundary(path):
    """u exactly on, and one ulp either side of, every cdf boundary, and at 0, 1 - ulp and 1:
    the sample lies in the closed texel whose density it reports (on a texel's edge by
    rounding at most), never in a zero-weight texel.  A tiny last column makes the row cdfs'
    rounding (the last entry is set to 1) show in the remapped u."""
    rng = np.random.default_rng(3)
    w = rng.uniform(0.05, 1.0, size=(4, 10))
    w[:, 0] = 0.0  # leading zero column
    w[1, 4] = 0.0
    w[:, -1] = rng.uniform(1e-7, 2e-7, size=4)
    w[2] = [
        0.0,
        0.6732655185893088,
        0.3428080423874833,
        0.13687617154257523,
        0.1148748719756762,
        0.8319432152802452,
        0.9214800195499495,
        0.6459721981904619,
        0.7565469048855985,
        1e-09,
    ]
    # that row's cdf reaches 1 only by its last entry being set to 1: u = 1 - ulp overshoots its texel
    assert (np.nextafter(1.0, 0.0) - d_cdf_before_last(w[2])) / (w[2, -1] / w[2].sum()) >= 1.0
    d = sampling.Distribution2D(w)
    cdfs = np.unique(np.concatenate([d.cond_cdf.ravel(), d.marginal.cdf]))
    edges = np.unique(
        np.concatenate([cdfs, np.nextafter(cdfs, 0.0), np.nextafter(cdfs, 1.0), [0.0, np.nextafter(1.0, 0.0), 1.0]])
    )
    edges = edges[(edges >= 0) & (edges <= 1)]
    ux, uy = [a.ravel() for a in np.meshgrid(edges, np.concatenate([edges, rng.uniform(size=20)]))]
    xy, dens = d.sample(np.column_stack([ux, uy]))
    assert np.all(dens > 0) and np.all(np.isfinite(xy))
    flat = (w / w.sum() * w.size).ravel()  # every texel's density differs
    assert len(np.unique(flat[flat > 0])) == np.count_nonzero(flat)
    y, x = np.divmod(np.argsort(flat)[np.searchsorted(np.sort(flat), dens)], 10)
    assert np.array_equal(flat[y * 10 + x], dens)
    assert np.all(x / 10 <= xy[:, 0]) and np.all(xy[:, 0] <= (x + 1) / 10)
    assert np.all(y / 4 <= xy[:, 1]) and np.all(xy[:, 1] <= (y + 1) / 4)


def test_distribution2d_float32_weights_give_float64_densities():
    w32 = np.array([[1, 3], [2, 7]], np.float32) * np.float32(0.1)
    w = w32.astype(np.float64)
    d = sampling.Distribution2D(w32)
    assert np.array_equal(d.density, w / w.sum() * 4)
    assert np.array_equal(d.cond_pmf, w / w.sum(axis=1, keepdims=True))


def test_distribution2d_clamps_out_of_range_input_to_the_edge_texels(path):
    w = np.arange(1.0, 7.0).reshape(2, 3)
    w[0, 0] = 0.0
    d = sampling.Distribution2D(w)
    dens = w / w.sum() * 6
    pts = np.array([[-0.5, 0.5], [1.0, 0.2], [1.7, 1.0], [0.4, -2.0], [0.5, 1.5]])
    assert np.array_equal(d.pdf(pts), [dens[1, 0], dens[0, 2], dens[1, 2], dens[0, 1], dens[1, 1]])
    # u below 0 or at / above 1 samples as u = 0 and u = 1 - ulp do
    top = np.nextafter(1.0, 0.0)
    a, da = d.sample(np.array([[-0.25, 0.1], [1.0, 0.7], [1.5, 0.7]]))
    b, db = d.sample(np.array([[0.0, 0.1], [top, 0.7], [top, 0.7]]))
    assert np.array_equal(a, b) and np.array_equal(da, db)
    # trailing zero-weight columns are never sampled, not even at u = 1, in any row (each row's
    # own cdf is searched, and it is exactly 1 from its last positive column on)
    d = sampling.Distribution2D(np.array([[1.0, 2.0, 0.0], [3.0, 0.0, 0.0]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xy, dens = d.sample(np.array([[1.0, 0.1], [1.5, 0.1], [top, 0.1], [1.0, 0.9], [1.5, 0.9], [top, 0.9]]))
    assert np.array_equal(dens, [2 / 6 * 6] * 3 + [3 / 6 * 6] * 3)  # w / total * (H * W)
    assert np.all(xy[:3, 0] <= 2 / 3) and np.all(xy[3:, 0] <= 1 / 3)
    assert np.array_equal(xy[0], xy[2]) and np.array_equal(xy[1], xy[2]) and np.array_equal(xy[3], xy[5])


W1 = [
    0.6732655185893088,
    0.3428080423874833,
    0.13687617154257523,
    0.1148748719756762,
    0.8319432152802452,
    0.9214800195499495,
    1e-09,
]  # cumsum of its pmf ends one ulp below 1; the last bin is tiny


def test_distribution1d_remaps_u_within_the_bin_and_below_one():
    d = sampling.Distribution1D(W1)
    pmf = np.array(W1) / np.sum(W1)
    cdf = np.concatenate([[0.0], np.cumsum(pmf)])
    top = np.nextafter(1.0, 0.0)
    assert (top - cdf[-2]) / pmf[-1] >= 1.0  # the raw remap of u = 1 - ulp overshoots
    i, p, rem = d.sample(np.array([0.5 * pmf[0], cdf[3] + 0.25 * pmf[3], top, 1.0]))
    assert np.array_equal(i, [0, 3, 6, 6]) and np.allclose(p, pmf[[0, 3, 6, 6]], rtol=1e-15)
    assert np.allclose(rem[:2], [0.5, 0.25], rtol=0, atol=1e-12)
    assert np.all(rem >= 0) and np.all(rem < 1)


def test_distribution1d_never_picks_a_zero_weight_bin_and_clamps_u():
    d = sampling.Distribution1D([0.0, 1.0, 3.0, 0.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        i, p, rem = d.sample(np.array([0.0, 0.25, 0.5, np.nextafter(1.0, 0.0), 1.0, -0.5, 1.5]))
    assert np.array_equal(i, [1, 2, 2, 2, 2, 1, 2]) and np.all(p > 0)
    assert np.array_equal(rem[[0, 1, 5]], [0.0, 0.0, 0.0])  # u on a bin's start: rem 0
    assert rem[2] == (0.5 - 0.25) / 0.75 and np.all(rem[3:] < 1) and rem[4] == rem[3] == rem[6]


def test_distribution1d_float32_weights_give_float64_probabilities():
    w32 = np.array([1, 3, 2, 7], np.float32) * np.float32(0.1)
    w = w32.astype(np.float64)
    d = sampling.Distribution1D(w32)
    assert np.array_equal(d.pmf, w / w.sum()) and d.total == w.sum()


@pytest.mark.parametrize("n", [1, 4])
def test_distribution1d_of_zero_weights_is_uniform(n):
    d = sampling.Distribution1D(np.zeros(n))
    assert d.total == 0.0 and np.array_equal(d.pmf, np.full(n, 1.0 / n))
    i, p, rem = d.sample(np.array([0.3, 0.9]))
    assert np.array_equal(i, np.floor(np.array([0.3, 0.9]) * n)) and np.all(p == 1.0 / n)
    assert np.allclose(rem, np.array([0.3, 0.9]) * n % 1.0, rtol=0, atol=1e-14)


def test_distribution1d_weights_below_one_are_normalised():
    d = sampling.Distribution1D([0.05, 0.15, 0.0, 0.3])
    assert np.allclose(d.pmf, [0.1, 0.3, 0.0, 0.6], rtol=1e-15) and d.total == pytest.approx(0.5, rel=1e-15)
    i, p, rem = d.sample(np.array([0.05, 0.25, 0.4, 0.7]))  # 0.4: the zero bin is skipped
    assert np.array_equal(i, [0, 1, 3, 3]) and np.allclose(rem, [0.5, 0.5, 0.0, 0.5], rtol=0, atol=1e-14)


def test_distribution1d_of_no_weights_is_empty():
    d = sampling.Distribution1D([])
    assert d.total == 0.0 and d.pmf.shape == (0,) and np.array_equal(d.cdf, [1.0])


def test_closed_cdf_gives_trailing_zero_bins_no_width():
    """Weights whose sum rounds below 1 (0.1 x 10 in float64) followed by zero bins: the cdf is
    exactly 1 from the last positive bin's end on, so no number below 1 lands in a zero bin."""
    pmf = np.array([[0.1] * 10 + [0.0, 0.0], [0.0] * 12])
    cdf = sampling.closed_cdf(pmf)
    assert cdf.shape == (2, 13)
    assert cdf[0, 0] == 0.0 and np.all(cdf[0, 10:] == 1.0) and cdf[0, 9] < 1.0
    assert np.all(cdf[1, :-1] == 0.0) and cdf[1, -1] == 1.0
    assert sampling.closed_cdf(np.array([0.5, 0.0, 0.5])).tolist() == [0.0, 0.5, 0.5, 1.0]


def test_distribution2d_never_samples_a_zero_texel_near_u_one():
    """Rows of ten 0.1 weights then zeros, a number just below 1 in every row: the last positive
    texel, density > 0, in both the compiled and the numpy paths (the rows' own cdfs searched)."""

    w = np.tile(np.array([0.1] * 10 + [0.0, 0.0]), (64, 1))
    d = sampling.Distribution2D(w)
    top = np.nextafter(1.0, 0.0)
    u = np.stack([np.full(64, top), (np.arange(64) + 0.5) / 64], axis=1)
    xy, dens = d.sample(u)
    assert np.all(dens == d.density[0, 9]) and np.all(dens > 0)  # texel 9's density (x at its right edge)
    assert np.all((xy[:, 0] >= 9 / 12) & (xy[:, 0] <= 10 / 12))
    assert np.array_equal(np.floor(xy[:, 1] * 64), np.arange(64))


def test_power_heuristic_works_in_float64_whatever_the_input_precision():
    """pdfs are taken as float64 first: long-double, float32 and integer pdfs weigh as their float64
    values do, pa^2 / (pa^2 + pb^2), and the weight is float64."""
    pa = np.array([1, 2, 5, 0, 3], np.longdouble) / 3
    pb = np.array([2, 1, 7, 1, 0], np.longdouble) / 7
    a, b = pa.astype(np.float64), pb.astype(np.float64)
    ref = sampling.power_heuristic(a, b)
    assert ref.dtype == np.float64 and np.allclose(ref, a * a / (a * a + b * b), rtol=1e-15, atol=0)
    for x, y in ((pa, b), (a, pb), (pa, pb)):
        w = sampling.power_heuristic(x, y)
        assert w.dtype == np.float64 and np.array_equal(w, ref)
    ia, ib = np.array([1, 2, 0, 3]), np.array([2, 2, 1, 0])
    assert np.array_equal(sampling.power_heuristic(ia, ib), [0.2, 0.5, 0.0, 1.0])
    assert np.array_equal(sampling.power_heuristic(ia.astype(np.float32), ib.astype(np.float32)), [0.2, 0.5, 0.0, 1.0])


def test_power_heuristic_of_two_delta_techniques_is_one():
    assert sampling.power_heuristic(np.array([np.inf]), np.array([np.inf])).tolist() == [1.0]
    assert sampling.power_heuristic(np.array([np.inf]), np.array([3.0])).tolist() == [1.0]


def _closed_by_hand(pmf):
    """closed_cdf's definition, one row at a time: 0, the running sums, then 1 from the end of
    the last positive bin on (from the end of the row for a row of zeros)."""
    pmf = np.asarray(pmf, np.float64)
    n = pmf.shape[-1]
    out = np.empty(pmf.shape[:-1] + (n + 1,))
    for idx in np.ndindex(pmf.shape[:-1]):
        row = pmf[idx]
        c = np.concatenate([[0.0], np.cumsum(row)])
        pos = np.flatnonzero(row > 0)
        c[(pos[-1] if len(pos) else n - 1) + 1 :] = 1.0
        out[idx] = c
    return out


def _pmfs(rng, shape):
    """Normalised random rows with leading, inner and trailing zero bins, a row of zeros and a
    row whose only positive bin is the last."""
    pmf = rng.uniform(0.05, 1.0, size=shape)
    flat = pmf.reshape(-1, shape[-1])
    flat[0, -3:] = 0.0
    flat[1, :2] = 0.0
    flat[2, 3] = 0.0
    flat[3] = 0.0
    flat[4, :-1] = 0.0
    s = flat.sum(axis=1, keepdims=True)
    flat /= np.where(s > 0, s, 1.0)
    return pmf


def test_closed_cdf_is_the_running_sum_closed_at_the_last_positive_bin():
    """(2, 3, 9) pmfs: the cdf over the last axis only, every row closed at its own last positive
    bin; float32 and list input summed in float64; n = 1 and n = 0 batches."""
    rng = np.random.default_rng(11)
    pmf = _pmfs(rng, (2, 3, 9))
    cdf = sampling.closed_cdf(pmf)
    assert cdf.shape == (2, 3, 10) and cdf.dtype == np.float64
    assert np.array_equal(cdf, _closed_by_hand(pmf))
    assert np.array_equal(sampling.closed_cdf(pmf[1]), _closed_by_hand(pmf[1]))
    assert np.array_equal(sampling.closed_cdf(pmf[0, 1]), _closed_by_hand(pmf[0, 1]))
    p32 = pmf.astype(np.float32)
    assert np.array_equal(sampling.closed_cdf(p32), _closed_by_hand(p32.astype(np.float64)))
    assert np.array_equal(sampling.closed_cdf(pmf[1].tolist()), _closed_by_hand(pmf[1]))
    assert np.array_equal(sampling.closed_cdf(np.array([[0.0], [0.25], [1.0]])), [[0.0, 1.0]] * 3)
    assert np.array_equal(sampling.closed_cdf(np.zeros((2, 3, 0))), np.ones((2, 3, 1)))


def _search_by_hand(cdf, rows, u):
    """Per number: np.searchsorted on its own row's cdf (the last j with cdf[j] <= u), below n."""
    n = cdf.shape[1] - 1
    return np.array([min(np.searchsorted(cdf[r], x, side="right") - 1, n - 1) for r, x in zip(rows, u)], np.int64)


@pytest.mark.parametrize("n", [1, 2, 3, 8, 13])
def test_search_rows_is_searchsorted_on_each_rows_own_cdf(n):
    """Every cdf value, one ulp either side, 0 and 1 - ulp, in every row: the last bin whose cdf
    is <= u (so a zero-width bin, leading or inner or trailing, is never returned), silently."""
    rng = np.random.default_rng(n)
    cdf = sampling.closed_cdf(_pmfs(rng, (6, max(n, 5)))[:, :n])  # cut rows: closed at 1 all the same
    top = np.nextafter(1.0, 0.0)
    vals = np.unique(
        np.concatenate(
            [
                cdf.ravel(),
                np.nextafter(cdf.ravel(), 0.0),
                np.nextafter(cdf.ravel(), 1.0),
                [0.0, top],
                rng.uniform(size=16),
            ]
        )
    )
    vals = vals[(vals >= 0.0) & (vals < 1.0)]
    rows, u = [a.ravel() for a in np.meshgrid(np.arange(len(cdf)), vals)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = oracle.search_rows(cdf, rows, u)
    assert got.dtype == np.int64 and np.array_equal(got, _search_by_hand(cdf, rows, u))
    assert np.array_equal(oracle.search_rows(cdf, rows[::-1].tolist(), u), _search_by_hand(cdf, rows[::-1], u))
    assert oracle.search_rows(cdf, np.zeros(0, np.int64), np.zeros(0)).shape == (0,)


def test_distribution2d_sample_is_the_inversion_by_hand(path):
    """Rows searched with np.searchsorted in cdfs built here, u remapped within the texel: the
    points and densities of both code paths, at every cdf boundary and one ulp either side."""
    rng = np.random.default_rng(5)
    w = rng.uniform(0.1, 1.0, size=(5, 7))
    w[:, 0] = 0.0
    w[1] = 0.0
    w[2, 3:] = 0.0
    w[3, 2] = 0.0
    w[4, -1] = 0.0
    rows = w.sum(axis=1)
    mpmf = rows / rows.sum()
    cond = np.where(rows[:, None] > 0, w / np.where(rows > 0, rows, 1.0)[:, None], 1.0 / 7)
    mcdf, ccdf = _closed_by_hand(mpmf), _closed_by_hand(cond)
    top = np.nextafter(1.0, 0.0)
    edges = np.unique(np.concatenate([ccdf.ravel(), mcdf]))
    edges = np.unique(np.concatenate([edges, np.nextafter(edges, 0.0), np.nextafter(edges, 1.0), [0.0, top]]))
    edges = edges[(edges >= 0.0) & (edges < 1.0)]
    ux, uy = [a.ravel() for a in np.meshgrid(edges, np.concatenate([edges, rng.uniform(size=8)]))]
    y = np.searchsorted(mcdf, uy, side="right") - 1
    vr = np.minimum((uy - mcdf[y]) / mpmf[y], top)
    x = np.array([np.searchsorted(ccdf[r], a, side="right") - 1 for r, a in zip(y, ux)])
    ur = np.minimum((ux - ccdf[y, x]) / cond[y, x], top)
    d = sampling.Distribution2D(w)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xy, dens = d.sample(np.column_stack([ux, uy]))
    assert np.array_equal(dens, w[y, x] / w.sum() * 35) and np.all(dens > 0)
    assert np.array_equal(xy, np.column_stack([(x + ur) / 7, (y + vr) / 5]))
