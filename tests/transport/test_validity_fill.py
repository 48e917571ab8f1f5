"""validity.py: the back-face threshold and the neighbour fill, against hand-made cases and an
independent fill written with scipy.ndimage.convolve."""

import numpy as np
import pytest
from scipy.ndimage import convolve

from usdlightvol.transport import validity


def test_invalid_from_the_reference_systems_fraction():
    assert validity.INVALID_BACKFACE_FRACTION == 0.1 and validity.FILL_PASSES == 8
    got = validity.invalid_mask(np.array([0.0, 0.0999, 0.1, 0.5, 1.0]))
    assert got.tolist() == [False, False, True, True, True]


def _reference_fill(values, valid, res, passes=8):
    """Each pass, every still-empty voxel with a filled voxel among its 26 neighbours (or itself)
    takes their mean; voxels never reached stay 0."""
    rx, ry, rz = res
    grid = values.reshape(rz, ry, rx, -1).astype(np.float64) * valid.reshape(rz, ry, rx, 1)
    ok = valid.reshape(rz, ry, rx).astype(np.float64)
    k = np.ones((3, 3, 3))
    for _ in range(passes):
        count = convolve(ok, k, mode="constant")
        total = np.stack([convolve(grid[..., c] * ok, k, mode="constant") for c in range(grid.shape[-1])], -1)
        fill = (ok == 0) & (count > 0)
        grid[fill] = total[fill] / count[fill][:, None]
        ok[fill] = 1.0
    return grid.reshape(values.shape)


@pytest.mark.parametrize("res,frac", [((5, 4, 3), 0.3), ((7, 2, 6), 0.7), ((1, 1, 9), 0.5), ((6, 6, 6), 0.95)])
def test_fill_matches_an_independent_convolution(res, frac):
    rng = np.random.default_rng(sum(res))
    n = int(np.prod(res))
    values = rng.normal(size=(n, 4))
    valid = rng.random(n) > frac
    valid[0] = True
    before = values.copy()
    out = validity.fill_invalid(values, valid, res)
    assert out.shape == values.shape and out.dtype == np.float64 and np.array_equal(values, before)
    assert np.allclose(out, _reference_fill(values, valid, res), rtol=0, atol=1e-12)
    assert np.array_equal(out[valid], values[valid])


def test_fill_spreads_one_voxel_a_pass_for_eight_passes():
    res = (10, 1, 1)
    values = np.zeros((10, 2))
    values[0] = (3.0, -1.0)
    valid = np.zeros(10, bool)
    valid[0] = True
    out = validity.fill_invalid(values, valid, res)
    assert out[:9].tolist() == [[3.0, -1.0]] * 9 and out[9].tolist() == [0.0, 0.0]


def test_fill_takes_the_mean_of_valid_neighbours_only():
    res = (3, 3, 3)
    values = np.full((27, 1), 100.0)  # invalid voxels' own values are ignored
    valid = np.zeros(27, bool)
    # x fastest: voxel (x, y, z) is index x + 3 y + 9 z
    for (x, y, z), v in [((0, 0, 0), 1.0), ((2, 2, 2), 5.0), ((1, 0, 0), 3.0)]:
        valid[x + 3 * y + 9 * z] = True
        values[x + 3 * y + 9 * z] = v
    out = validity.fill_invalid(values, valid, res)[:, 0]
    assert out[13] == pytest.approx(3.0)  # centre: mean of all three
    assert out[2] == pytest.approx(3.0)  # (2, 0, 0): neighbours (1, 0, 0) only
    assert out[3] == pytest.approx(2.0)  # (0, 1, 0): (0, 0, 0) and (1, 0, 0)
    assert out[26 - 1] == pytest.approx(5.0)  # (1, 2, 2): (2, 2, 2) only


def test_fill_with_everything_valid_or_nothing_valid():
    values = np.arange(24.0).reshape(8, 3)
    assert np.array_equal(validity.fill_invalid(values, np.ones(8, bool), (2, 2, 2)), values)
    assert np.array_equal(validity.fill_invalid(values, np.zeros(8, bool), (2, 2, 2)), np.zeros((8, 3)))


TET = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TET_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])  # every directed edge once, reversed once


def _prims(*parts):
    """Concatenate (vertices, triangles) parts into one scene; prim k is part k."""
    verts, tris, prim_of, base = [], [], [], 0
    for k, (v, t) in enumerate(parts):
        verts.append(v)
        tris.append(np.asarray(t) + base)
        prim_of += [k] * len(t)
        base += len(v)
    return np.concatenate(verts), np.concatenate(tris), np.array(prim_of)


def test_closed_triangles_of_no_triangles_and_of_one():
    got = validity.closed_triangles(TET, np.zeros((0, 3), np.int64), np.zeros(0, np.int64))
    assert got.shape == (0,) and got.dtype == bool
    assert validity.closed_triangles(TET, TET_FACES[:1], np.zeros(1, np.int64)).tolist() == [False]


def test_unreferenced_vertices_change_nothing():
    extra = np.array([[5.0, 5.0, 5.0], [0.0, 0.0, 0.0]])  # unused points, one on a corner
    v, t, p = _prims((np.concatenate([TET, extra]), TET_FACES), (TET + 3.0, TET_FACES[1:]))
    assert validity.closed_triangles(v, t, p).tolist() == [True] * 4 + [False] * 3


def test_a_face_used_twice_opens_its_prim():
    # prim 1 lists one face twice: every edge still has an opposite, but two repeat
    v, t, p = _prims((TET, TET_FACES), (TET + 3.0, np.concatenate([TET_FACES, TET_FACES[:1]])))
    assert validity.closed_triangles(v, t, p).tolist() == [True] * 4 + [False] * 5
    v, t, p = _prims((TET, np.concatenate([TET_FACES, TET_FACES])))  # every face twice
    assert validity.closed_triangles(v, t, p).tolist() == [False] * 8


def test_degenerate_triangles_open_only_their_own_prim():
    # prim 0: two slivers (0, 0, j) at its lowest corner (a repeated degenerate edge 0->0), every
    # point of it used; prim 1 closed
    sliver = (TET[:3], np.array([[0, 0, 1], [0, 0, 2]]))
    v, t, p = _prims(sliver, (TET + 3.0, TET_FACES))
    assert validity.closed_triangles(v, t, p).tolist() == [False] * 2 + [True] * 4


def test_inside_fraction_counts_open_back_faces_from_exactly_the_enclosed_fraction():
    closed = np.array([0.0, 0.0, 0.05])
    opened = np.array([validity.ENCLOSED_FRACTION, np.nextafter(validity.ENCLOSED_FRACTION, 0.0), 0.0])
    front = 1.0 - closed - opened  # the rest on front faces: the behind-the-cards rule stays out
    assert validity.inside_fraction(closed, opened, front).tolist() == [validity.ENCLOSED_FRACTION, 0.0, 0.05]
