"""Boxes, the measured error of coarser grids and the layout a lighting bake chooses (numeric only)."""

from __future__ import annotations

import numpy as np
import pytest

from usdlightvol.numeric import boxes, interpolation_error, refinement


def test_cover_holds_every_marked_cell_in_disjoint_boxes():
    rng = np.random.default_rng(3)
    for _ in range(20):
        mask = rng.random((7, 5, 6)) < rng.uniform(0.05, 0.5)
        found = boxes.cover(mask, scale=4)
        inside = np.zeros(mask.shape, int)
        for lo, hi in found:
            inside[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] += 1
        assert np.all(inside[mask] == 1)
        assert inside.max() <= 1  # disjoint


def test_cover_splits_an_l_shape_and_keeps_a_block_whole():
    mask = np.zeros((8, 8, 2), bool)
    mask[:, :2] = True  # an L: a bar along x and one along y
    mask[:2, :] = True
    found = boxes.cover(mask, scale=4)
    assert len(found) == 2
    assert sum(boxes.cost(lo, hi, 4) for lo, hi in found) < boxes.cost((0, 0, 0), (8, 8, 2), 4)
    block = np.zeros((8, 8, 8), bool)
    block[2:5, 2:6, 1:3] = True
    assert boxes.cover(block, scale=4) == [((2, 2, 1), (5, 6, 3))]
    assert boxes.cover(np.zeros((3, 3, 3), bool)) == []


def _flat(field: np.ndarray) -> np.ndarray:
    """An (Rx, Ry, Rz) array as flat voxel values, x fastest."""
    return np.moveaxis(field, (0, 1, 2), (2, 1, 0)).ravel()


def _error(f: np.ndarray, coarse, sigma: float = 0.0, valid=None, seed: int = 0) -> np.ndarray:
    r = f.shape
    L0 = np.repeat(_flat(f)[:, None], 3, axis=1)
    n = len(L0)
    if sigma:
        L0 = L0 + sigma * np.random.default_rng(seed).normal(size=L0.shape)
    valid = np.ones(n) if valid is None else valid
    return interpolation_error.grid_error(L0, np.zeros((n, 3, 3)), np.full((n, 3), sigma), valid, r, coarse)


def test_a_linear_field_shows_no_error_inside_and_the_clamp_at_the_faces():
    r = (32, 8, 8)
    x = np.arange(r[0], dtype=float)[:, None, None] * np.ones(r)
    e = _error(100.0 + x, (8, 8, 8))
    assert np.allclose(e[4:-4], 0.0, atol=1e-9)  # trilinear is exact between the coarse centres
    # beyond the outer coarse centre (2 pilot voxels in) the runtime reads the outer value
    assert e[0].max() > 0 and e[-1].max() > 0


def test_a_smooth_field_shows_the_square_of_the_spacing():
    r = (64, 4, 4)
    x = (np.arange(r[0], dtype=float) + 0.5)[:, None, None] * np.ones(r)
    f = 1000.0 + (x - 32.0) ** 2
    e4, e8 = _error(f, (16, 4, 4)), _error(f, (8, 4, 4))
    inner = slice(16, 48)
    assert e8[inner].mean() / e4[inner].mean() == pytest.approx(4.0, rel=0.15)


def test_the_pilot_noise_is_taken_out():
    """A flat field plus noise of its stated standard error: the measured error stays near 0
    (without the noise removal it would be about the noise, 0.05)."""
    r = (16, 16, 16)
    e = _error(np.ones(r), (8, 8, 8), sigma=0.05)
    assert e.mean() < 0.002


def test_invalid_voxels_count_zero():
    r = (16, 8, 8)
    x = np.arange(r[0], dtype=float)[:, None, None] * np.ones(r)
    valid = np.ones(int(np.prod(r)))
    valid[::2] = 0
    e = _error(1.0 + x**2, (4, 4, 4), valid=valid)
    ok = interpolation_error.grid(valid, r)
    assert np.all(e[ok == 0] == 0) and e[ok > 0].max() > 0


def _error_of(c: np.ndarray):
    """An error_of for plan: a field c of relative error at the pilot's own spacing, growing as
    the square of the spacing (what grid_error measures of a smooth field)."""
    pilot = np.array(c.shape)

    def error_of(res):
        s = float(np.max(pilot / np.array(res)))
        return c * s**2

    return error_of


def test_plan_refines_where_the_error_is_and_keeps_the_budget():
    """All the interpolation error in one corner: the layout puts a finer box over that corner,
    keeps to the budget and predicts far less error than the uniform grid of the same voxels."""
    c = np.full((32, 32, 32), 1e-5)
    c[:6, :6, :6] = 0.2
    budget = 32**3 // 4
    lay = refinement.plan(_error_of(c), c.shape, 32**3, budget)
    assert lay.voxels <= budget
    assert lay.boxes and lay.boxes[0]
    lo, hi = lay.boxes[0][0]
    parent = np.array(lay.parent)
    corner = np.array([6, 6, 6]) / 32 * parent
    assert np.all(np.array(lo) == 0) and np.all(np.array(hi) >= np.floor(corner))
    uniform = refinement.uniform((32, 32, 32), budget)
    flat = float(_error_of(c)(uniform).sum()) / 32**3
    assert lay.predicted < 0.5 * flat
    # a finer level lies inside one coarser box
    for k in range(1, len(lay.boxes)):
        for lo, hi in lay.boxes[k]:
            assert any(np.all(np.array(lo) >= a) and np.all(np.array(hi) <= b) for a, b in lay.boxes[k - 1])


def test_plan_of_a_smooth_field_is_the_uniform_grid():
    """The same error everywhere: no layout is predicted better than the uniform grid of the
    budget, which the plan then returns (never worse than uniform)."""
    c = np.full((24, 24, 24), 0.01)
    lay = refinement.plan(_error_of(c), c.shape, 24**3, 24**3 // 4)
    assert lay.boxes == [] and lay.parent == refinement.uniform((24, 24, 24), 24**3 // 4)


def test_plan_stops_at_the_target():
    c = np.full((32, 32, 32), 1e-6)
    c[:4, :4, :4] = 0.3
    full = refinement.plan(_error_of(c), c.shape, 32**3, 32**3 // 2)
    cheap = refinement.plan(_error_of(c), c.shape, 32**3, 32**3 // 2, target=2.0 * full.predicted)
    assert cheap.predicted <= 2.0 * full.predicted
    assert cheap.voxels <= full.voxels
