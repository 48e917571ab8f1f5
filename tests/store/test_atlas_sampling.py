"""Trilinear atlas sampling and the atlas UVW mapping at random points, against
scipy.ndimage.map_coordinates(order=1) on each volume's own voxel grid (an independent
interpolator; mode "nearest" is the clamp-to-edge the padding and hardware filtering give)."""

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom
from scipy.ndimage import map_coordinates

from usdlightvol.runtime.evaluate import evaluate_sh, sample_trilinear
from usdlightvol.store import atlas
from usdlightvol.usd import schema


def _interp(grid: np.ndarray, coords_xyz: np.ndarray) -> np.ndarray:
    """grid (D, H, W, C), coords (N, 3) in texel units (x, y, z; centre of texel i at i) -> (N, C)."""
    zyx = coords_xyz[:, ::-1].T
    return np.stack(
        [map_coordinates(grid[..., c], zyx, order=1, mode="nearest") for c in range(grid.shape[-1])], axis=1
    )


def test_sample_trilinear_matches_map_coordinates_at_random_points():
    rng = np.random.default_rng(3)
    image = rng.normal(size=(5, 7, 9, 4))
    uvw = rng.uniform(-0.2, 1.2, size=(4000, 3))  # inside and beyond the border
    size = np.array([9, 7, 5])
    expect = _interp(image, uvw * size - 0.5)
    assert np.allclose(sample_trilinear(image, uvw), expect, rtol=0, atol=1e-12)


def _volumes(rng):
    vols = []
    for k, res in enumerate([(4, 3, 2), (5, 5, 5), (1, 2, 3), (6, 1, 1)]):
        n = int(np.prod(res))
        vols.append((f"/V{k}", res, rng.random((n, 3)) * 4.0, rng.normal(size=(n, 3, 3))))
    vols.append(("/Twin", vols[0][1], vols[0][2], vols[0][3]))  # stored once, same entries
    return vols


def _half(a):
    return a.astype(np.float16).astype(np.float64)


def _own_grids(res, L0, L1):
    """The volume's three textures as (Rz, Ry, Rx, 4) grids (x fastest), half-rounded as stored."""
    rx, ry, rz = res
    return [_half(t).reshape(rz, ry, rx, 4) for t in atlas.textures(L0, L1)]


@pytest.mark.parametrize("through_file", [False, True])
def test_atlas_islands_sample_like_their_own_grids(tmp_path, through_file):
    rng = np.random.default_rng(4)
    vols = _volumes(rng)
    at = atlas.build(vols)
    assert all(np.array_equal(a[0], b[0]) for a, b in zip(at.entries[-1], at.entries[0]))  # twin stored once
    pad = [np.prod(np.array(r) + 2) for _, r, _, _ in vols[:-1]]
    assert np.prod(at.image.shape[:3]) < 2 * 3 * sum(pad)  # packed, not a loose grid
    image = at.image
    if through_file:
        atlas.write(str(tmp_path / "a.exr"), at)
        image = atlas.read(str(tmp_path / "a.exr"))
    corners = np.array(np.meshgrid([0, 1], [0, 1], [0, 1])).reshape(3, -1).T.astype(float)
    for (path, res, L0, L1), entry in zip(vols, at.entries):
        rel = np.vstack([rng.random((3000, 3)), corners])  # rel = saturate(local + 0.5)
        grids = _own_grids(res, L0, L1)
        coords = rel * np.array(res) - 0.5
        for t in range(3):
            lo, scale = entry[t]
            got = sample_trilinear(image, lo + rel * scale)
            assert np.allclose(got, _interp(grids[t], coords), rtol=0, atol=1e-9), (path, t)


def test_atlas_uvw_bounds_lie_on_island_texel_faces():
    rng = np.random.default_rng(5)
    vols = _volumes(rng)
    at = atlas.build(vols)
    D, H, W, _ = at.image.shape
    size = np.array([W, H, D])
    for (_path, res, L0, L1), entry in zip(vols, at.entries):
        for t, grid in enumerate(_own_grids(res, L0, L1)):
            lo, scale = entry[t]
            assert np.allclose(scale * size, res)  # the island spans res texels
            p = np.rint(lo * size).astype(int)  # first data texel (x, y, z)
            assert np.allclose(lo * size, p)
            x, y, z = p
            rx, ry, rz = res
            assert np.array_equal(at.image[z : z + rz, y : y + ry, x : x + rx], grid.astype(np.float32))
            # one texel of padding all round, copied from the edge
            padded = at.image[z - 1 : z + rz + 1, y - 1 : y + ry + 1, x - 1 : x + rx + 1]
            assert np.array_equal(padded, np.pad(grid, ((1, 1), (1, 1), (1, 1), (0, 0)), mode="edge"))


def _authored_stage(tmp_path, vols, worlds):
    at = atlas.build(vols)
    file = str(tmp_path / "atlas.exr")
    atlas.write(file, at)
    st = Usd.Stage.CreateInMemory()
    T = Sdf.ValueTypeNames
    for (path, _, _, _), world, entry in zip(vols, worlds, at.entries):
        prim = st.DefinePrim(path, "Xform")
        # the volume stays where it was baked (evaluate maps points through the current
        # transform); hard edges, so the smallest containing volume is read alone
        UsdGeom.Xformable(prim).AddTransformOp().Set(Gf.Matrix4d(*np.asarray(world).ravel().tolist()))
        prim.CreateAttribute(schema.SMOOTH_BLENDING, T.Float).Set(0.0)
        prim.CreateAttribute(schema.WORLD_TO_LOCAL, T.Matrix4d).Set(Gf.Matrix4d(*np.linalg.inv(world).ravel().tolist()))
        prim.CreateAttribute(schema.ATLAS_FILE, T.Asset).Set(Sdf.AssetPath(file))
        prim.CreateAttribute(schema.UVW_MIN, T.Float3Array).Set([tuple(e[0]) for e in entry])
        prim.CreateAttribute(schema.UVW_SCALE, T.Float3Array).Set([tuple(e[1]) for e in entry])
    return st


def _world(scale, degrees, axis, offset):
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    R = np.eye(3) + s * K + (1 - c) * K @ K  # Rodrigues, column vectors
    m = np.eye(4)
    m[:3, :3] = np.diag(scale) @ R.T  # row vectors: p_world = p_local @ m
    m[3, :3] = offset
    return m


@pytest.mark.parametrize("small_first", [False, True])
def test_evaluate_sh_samples_the_smallest_containing_volume_at_world_points(tmp_path, small_first):
    rng = np.random.default_rng(6)
    big = ("/Big", (5, 4, 3), rng.random((60, 3)), rng.normal(size=(60, 3, 3)))
    small = ("/Small", (3, 2, 4), rng.random((24, 3)) + 2.0, rng.normal(size=(24, 3, 3)))
    worlds = [
        _world((4.0, 3.0, 2.0), 25.0, (1, 2, 3), (10.0, -2.0, 5.0)),
        _world((1.0, 1.5, 0.8), -40.0, (0, 1, 1), (10.3, -2.2, 5.1)),
    ]
    order = [1, 0] if small_first else [0, 1]  # the prims' traversal order
    st = _authored_stage(tmp_path, [[big, small][i] for i in order], [worlds[i] for i in order])
    pts = rng.uniform(-3.0, 3.0, size=(4000, 3)) + (10.0, -2.0, 5.0)
    L0, L1 = evaluate_sh(st, pts)
    expect0 = np.zeros((len(pts), 3))
    expect1 = np.zeros((len(pts), 3, 3))
    chosen = np.zeros(len(pts), bool)
    for (_path, res, l0, l1), world in zip([small, big], worlds[::-1]):  # smallest first
        local = np.column_stack([pts, np.ones(len(pts))]) @ np.linalg.inv(world)
        inside = np.all(np.abs(local[:, :3]) < 0.5, axis=1) & ~chosen
        coords = (local[inside, :3] + 0.5) * np.array(res) - 0.5
        g0 = _half(l0).reshape(res[2], res[1], res[0], 3)
        expect0[inside] = _interp(g0, coords)
        for c in range(3):
            g1 = _half(l1[:, c, :]).reshape(res[2], res[1], res[0], 3)
            expect1[inside, c] = _interp(g1, coords)
        chosen |= inside
    assert 0.05 < chosen.mean() < 0.95 and np.any(chosen & (np.abs(pts - (10.3, -2.2, 5.1)).max(1) < 0.3))
    assert np.allclose(L0, expect0, rtol=0, atol=2e-6) and np.allclose(L1, expect1, rtol=0, atol=2e-6)
