"""VDB and EXR atlas round trips, packing, and the runtime reference against the grids."""

import numpy as np
import pytest
from pxr import Gf

from usdlightvol.store import atlas, vdb
from usdlightvol.usd.volumes import LightVolume


def _volume(res=(3, 4, 5)):
    world = np.eye(4)
    rot = np.array(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 2, 3), 30.0))).reshape(4, 4)
    world = np.diag([2.0, 0.5, 3.0, 1.0]) @ rot
    world[3, :3] = (10.0, -5.0, 1e4)
    return LightVolume("/V", world, res)


def _data(n, rng):
    L0 = rng.random((n, 3))
    L1 = rng.normal(size=(n, 3, 3)) * 0.3
    L0[0] = 0.0
    L1[0] = 0.0  # a zero voxel must stay active
    return L0, L1


def test_vdb_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    vol = _volume()
    L0, L1 = _data(vol.voxel_count, rng)
    valid = (rng.random(vol.voxel_count) > 0.2).astype(float)
    path = str(tmp_path / "v.vdb")
    vdb.write(path, vol, L0, L1, valid, {"samples": 64})
    back = vdb.read(path)
    assert back["resolution"] == vol.resolution
    assert np.allclose(back["L0"], L0, atol=1e-6) and np.allclose(back["L1"], L1, atol=1e-6)
    assert np.array_equal(back["validity"], valid)
    assert back["metadata"]["primPath"] == "/V" and "L0 + dot(L1, n)" in back["metadata"]["convention"]
    for name in ("L0", "L1r", "L1g", "L1b", "validity"):
        assert back["grids"][name].activeVoxelCount() == vol.voxel_count
        assert np.all(np.asarray(back["grids"][name].background) == 0.0)  # outside the box reads 0
    centres = vol.centres_world()
    g = back["grids"]["L0"]
    rx, ry, _ = vol.resolution
    for flat in (0, 7, vol.voxel_count - 1):
        i, j, k = flat % rx, (flat // rx) % ry, flat // (rx * ry)
        assert np.allclose(g.transform.indexToWorld((i, j, k)), centres[flat], atol=1e-6)


def test_a_vdb_cut_short_anywhere_does_not_read_back(tmp_path):
    """The commit's check of a written VDB (issue 22, item 2): the whole file reads back, and
    the file cut at any of 64 lengths does not."""
    rng = np.random.default_rng(1)
    vol = _volume()
    L0, L1 = _data(vol.voxel_count, rng)
    se = np.full((vol.voxel_count, 3), 0.01)
    path = tmp_path / "v.vdb"
    written = vdb.write(str(path), vol, L0, L1, np.ones(vol.voxel_count), {}, se, np.zeros((vol.voxel_count, 3, 3)))
    assert written[0] == ("L0", vol.voxel_count) and written[-1] == ("stderrL1", vol.voxel_count)
    assert vdb.reads_back(str(path), written)
    whole = path.read_bytes()
    cut = tmp_path / "cut.vdb"
    for length in np.unique(np.linspace(0, len(whole) - 1, 64).astype(int)):
        cut.write_bytes(whole[:length])
        assert not vdb.reads_back(str(cut), written), f"{length} of {len(whole)} bytes read back as whole"


def test_pack_no_overlap_and_within_limits():
    rng = np.random.default_rng(1)
    sizes = [rng.integers(3, 40, size=3) for _ in range(25)]
    pos, ext = atlas.pack(sizes)
    boxes = [(p, p + s) for p, s in zip(pos, sizes)]
    for a in range(len(boxes)):
        assert np.all(boxes[a][1] <= ext) and np.all(boxes[a][0] >= 0)
        for b in range(a):
            overlap = np.all((boxes[a][0] < boxes[b][1]) & (boxes[b][0] < boxes[a][1]))
            assert not overlap
    assert np.prod(ext) < 3 * sum(np.prod(s) for s in sizes)  # not wasteful


# atlas islands, UVW bounds and trilinear sampling at random points: tests/store/test_atlas_sampling.py


def test_half_overflow_is_clamped_with_warning(caplog):
    L0 = np.full((1, 3), 1e6)
    at = atlas.build([("/Hot", (1, 1, 1), L0, np.zeros((1, 3, 3)))])
    assert at.clamped == ["/Hot"]
    assert np.isfinite(at.image).all() and at.image.max() == pytest.approx(65504.0)
    assert any("/Hot" in r.message for r in caplog.records)
