"""Exact checks of blend.py's pieces against independent computations (mutation testing)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from tests.support.runtime_scenes import box_volume, synthetic
from usdlightvol.runtime import blend
from usdlightvol.store import atlas as atlas_io


def _image(seed=0, shape=(5, 6, 7, 4)):
    return np.random.default_rng(seed).uniform(-1.0, 2.0, size=shape)


def _scipy_trilinear(image, uvw):
    """Independent trilinear read, clamped at the border: texel centres at (i + 0.5) / size."""
    D, H, W, C = image.shape
    coords = [uvw[:, 2] * D - 0.5, uvw[:, 1] * H - 0.5, uvw[:, 0] * W - 0.5]
    return np.stack([map_coordinates(image[..., c], coords, order=1, mode="nearest") for c in range(C)], axis=1)


def _constant(value, l1, res=(4, 4, 4)):
    n = int(np.prod(res))
    return (np.tile(np.asarray(value, float), (n, 1)), np.tile(np.asarray(l1, float)[None, None, :], (n, 3, 1)), res)


def test_trilinear_matches_scipy_inside_and_beyond_the_border():
    image = _image()
    uvw = np.random.default_rng(1).uniform(-0.3, 1.3, size=(400, 3))
    got = blend.sample_trilinear(image, uvw)
    assert got.shape == (400, 4)
    assert got == pytest.approx(_scipy_trilinear(image, uvw), abs=1e-12)


def _window_volume(image, local_window=((0.1, 0.2, 0.3), (0.5, 0.4, 0.6))):
    """A volume whose three textures are different windows of `image` (normalised uvw)."""
    lo, sc = (np.asarray(a, float) for a in local_window)
    uvw_min = np.stack([lo, lo[::-1] * 0.5, lo * 0.3])
    uvw_scale = np.stack([sc, sc[::-1], sc * 0.8])
    rot = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    return blend.RuntimeVolume(
        path="/W",
        world_to_local=np.eye(4),
        uvw_min=uvw_min,
        uvw_scale=uvw_scale,
        colour=np.array([2.0, 0.5, 1.5]),
        rotation=rot,
    )


def test_sample_volume_reads_each_texture_window_rotates_and_tints():
    image = _image(2)
    v = _window_volume(image)
    local = np.random.default_rng(3).uniform(-0.9, 0.9, size=(300, 3))  # also beyond the faces
    L0, L1 = blend.sample_volume(v, image, local)
    rel = np.clip(local + 0.5, 0.0, 1.0)
    tex = [_scipy_trilinear(image, v.uvw_min[t] + rel * v.uvw_scale[t]) for t in range(3)]
    e0, e1 = atlas_io.untextures(*tex)
    assert L0 == pytest.approx(e0 * v.colour, abs=1e-12)
    assert L1 == pytest.approx(np.einsum("ncj,jk->nck", e1, v.rotation) * v.colour[None, :, None], abs=1e-12)


def test_sample_mask_reads_its_window_and_clips_to_0_1():
    image = _image(5)
    v = _window_volume(image)
    v.shadow_uvw = (np.array([0.05, 0.3, 0.2]), np.array([0.6, 0.5, 0.7]))
    local = np.random.default_rng(6).uniform(-0.9, 0.9, size=(300, 3))
    got = blend.sample_mask(v, image, local)
    rel = np.clip(local + 0.5, 0.0, 1.0)
    raw = _scipy_trilinear(image, v.shadow_uvw[0] + rel * v.shadow_uvw[1])
    assert (raw < 0).any() and (raw > 1).any()  # the clip is exercised both ways
    assert got == pytest.approx(np.clip(raw, 0.0, 1.0), abs=1e-12)
    v.shadow_uvw = None
    ones = blend.sample_mask(v, image, local[:7])
    assert ones.shape == (7, 4) and (ones == 1.0).all()


def test_edge_mask_by_hand():
    inv = np.array([5.0, np.inf, 10.0])
    local = np.array(
        [
            [0.4, 0.0, -0.45],  # x: 0.1 * 5, y hard, z: 0.05 * 10 -> 0.25
            [-0.4, 0.49, 0.0],  # x near the -x face: 0.1 * 5; z deep -> 0.5
            [0.0, 0.0, 0.0],  # deep inside -> 1
            [0.6, 0.0, 0.0],
        ]
    )  # beyond the +x face -> 0
    assert blend.edge_mask(local, inv) == pytest.approx([0.25, 0.5, 1.0, 0.0], abs=1e-12)


def test_inv_edge_in_metres_and_the_hard_edge():
    rot = np.linalg.qr(np.random.default_rng(7).normal(size=(3, 3)))[0]
    world = np.eye(4)
    world[:3, :3] = np.diag([200.0, 300.0, 400.0]) @ rot  # row vectors: axis lengths 2, 3, 4 m at cm
    world[3, :3] = (5.0, -6.0, 7.0)
    assert blend.inv_edge(world, 0.01, 0.5) == pytest.approx([4.0, 6.0, 8.0], rel=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division by zero on the way
        hard = blend.inv_edge(world, 0.01, 0.0)
    assert hard.shape == (3,) and np.isinf(hard).all()
    assert np.isinf(blend.inv_edge(world, 0.01, -1.0)).all()


def test_rotation_of_a_4x4_with_translation():
    q = np.linalg.qr(np.random.default_rng(8).normal(size=(3, 3)))[0]
    m = np.eye(4)
    m[:3, :3] = np.diag([2.0, 0.5, 3.0]) @ q
    m[3, :3] = (10.0, -20.0, 30.0)
    assert blend.rotation_of(m) == pytest.approx(q, abs=1e-12)


def test_order_puts_additive_first_then_weight_then_size_then_path():
    def vol(path, size, weight=0.0, additive=False):
        return blend.RuntimeVolume(
            path=path,
            world_to_local=np.diag([1 / size, 1 / size, 1 / size, 1.0]),
            uvw_min=np.zeros((3, 3)),
            uvw_scale=np.zeros((3, 3)),
            weight=weight,
            additive=additive,
        )

    vs = [
        vol("/R", 1.0, weight=5.0),
        vol("/A", 4.0, additive=True),
        vol("/S", 2.0),
        vol("/T", 1.0),
        vol("/B", 1.0),
        vol("/C", 2.0, additive=True, weight=1.0),
    ]
    assert blend.order(vs) == [5, 1, 0, 4, 3, 2]
    mirrored = vol("/M", 3.0)
    mirrored.world_to_local[0, 0] *= -1
    assert mirrored.world_volume == pytest.approx(27.0, rel=1e-12)


def test_no_volumes_or_no_points():
    pts = np.zeros((3, 3))
    L0, L1 = blend.volume_sh([], [], pts)
    assert L0.shape == (3, 3) and L1.shape == (3, 3, 3) and not L0.any() and not L1.any()
    out = blend.volume_sh([], [], pts, shadows=True)
    assert len(out) == 3 and out[2].shape == (3, 4) and (out[2] == 1.0).all()


def test_inside_includes_the_tolerance_band_and_no_more():
    at, e = synthetic([_constant((0.5,) * 3, (0.0, 0.0, 0.0))])
    v = box_volume(e[0], (0, 0, 0), (1, 1, 1), blend_width=0.0)
    tol = blend.INSIDE_TOLERANCE
    pts = np.array([[0.5, 0.0, 0.0], [0.5 + tol, 0.0, 0.0], [-(0.5 + tol), 0.5, 0.0], [0.5 + 2 * tol, 0.0, 0.0]])
    L0, _ = blend.volume_sh([v], [at.image], pts)
    assert L0[:, 0] == pytest.approx([0.5, 0.5, 0.5, 0.0], abs=1e-12)


def test_l1_blends_and_adds_exactly():
    # A (weight 1) over B (weight 0) in A's fade, plus an additive volume C: all with L1
    fields = [
        _constant((1.0,) * 3, (0.25, -0.5, 0.125)),
        _constant((3.0,) * 3, (0.5, 0.25, -0.75)),
        _constant((0.5,) * 3, (0.0625, 0.125, 0.25)),
    ]
    at, e = synthetic(fields)
    a = box_volume(e[0], (0, 0, 0), (2, 2, 2), weight=1.0, blend_width=0.5, path="/A")
    b = box_volume(e[1], (0, 0, 0), (6, 6, 6), weight=0.0, path="/B")
    c = box_volume(e[2], (0, 0, 0), (8, 8, 8), additive=True, path="/C")
    p = np.array([[0.9, 0.0, 0.0]])  # mask 0.2 (0.1 m inside A's 0.5 m fade)
    L0, L1 = blend.volume_sh([a, b, c], [at.image], p)
    l1 = 0.2 * np.array(fields[0][1][0, 0]) + 0.8 * np.array(fields[1][1][0, 0]) + fields[2][1][0, 0]
    assert L0[0] == pytest.approx([0.2 * 1.0 + 0.8 * 3.0 + 0.5] * 3, abs=1e-9)
    assert L1[0] == pytest.approx(np.tile(l1, (3, 1)), abs=1e-9)


def test_the_overdraw_cap_counts_only_the_additive_volumes_that_contain_the_point():
    at, e = synthetic([_constant((0.25,) * 3, (0.0, 0.0, 0.0)), _constant((0.5,) * 3, (0.0, 0.0, 0.0))])
    first = box_volume(e[0], (5, 0, 0), (1, 1, 1), additive=True, weight=1.0, path="/First")  # elsewhere
    second = box_volume(e[1], (0, 0, 0), (1, 1, 1), additive=True, weight=0.0, path="/Second")
    L0, _ = blend.volume_sh([first, second], [at.image], np.zeros((1, 3)), max_overdraw=1)
    assert L0[0] == pytest.approx([0.5] * 3, abs=1e-12)


def test_two_additive_volumes_add_their_l1():
    fields = [_constant((0.25,) * 3, (0.125, 0.0, -0.25)), _constant((0.5,) * 3, (0.0, 0.5, 0.25))]
    at, e = synthetic(fields)
    a = box_volume(e[0], (0, 0, 0), (2, 2, 2), additive=True, weight=1.0, path="/A")
    b = box_volume(e[1], (0, 0, 0), (2, 2, 2), additive=True, weight=0.0, path="/B")
    L0, L1 = blend.volume_sh([a, b], [at.image], np.zeros((1, 3)))
    assert L0[0] == pytest.approx([0.75] * 3, abs=1e-12)
    assert L1[0] == pytest.approx(np.tile([0.125, 0.5, 0.0], (3, 1)), abs=1e-12)
