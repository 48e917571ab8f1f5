"""atlas.py: packing order and limits, the exact island layout, the half-float edge cases, dedup,
the EXR header and the error messages; written to kill mutants the sampling tests let live
(docs/mutation.md)."""

import logging

import numpy as np
import OpenImageIO as oiio
import pytest

from usdlightvol import BakeError
from usdlightvol.store import atlas


def test_pack_places_the_largest_first_at_the_origin():
    sizes = [np.array([2, 2, 2]), np.array([3, 1, 1]), np.array([5, 4, 3]), np.array([1, 1, 1])]
    positions, extent = atlas.pack(sizes)
    assert positions[2].tolist() == [0, 0, 0]
    assert all(p.dtype.kind == "i" for p in positions) and extent.dtype.kind == "i"
    for i in range(4):  # no overlaps, all inside the extent
        assert np.all(positions[i] + sizes[i] <= extent)
        for j in range(i):
            lo = np.maximum(positions[i], positions[j])
            hi = np.minimum(positions[i] + sizes[i], positions[j] + sizes[j])
            assert np.any(hi <= lo)


def test_pack_eight_cubes_without_gaps():
    positions, extent = atlas.pack([np.array([2, 2, 2])] * 8)
    assert np.prod(extent) == 64 and len({tuple(p) for p in positions}) == 8  # touching, not apart


def test_pack_keeps_to_the_axis_limit():
    assert atlas.pack([np.array([atlas.MAX_AXIS, 1, 1])])[1].tolist() == [atlas.MAX_AXIS, 1, 1]
    with pytest.raises(BakeError, match="do not fit in a 2048\\^3 atlas"):
        atlas.pack([np.array([atlas.MAX_AXIS + 1, 1, 1])])
    # the candidate beyond the limit is skipped, the next one taken
    positions, extent = atlas.pack([np.array([2000, 4, 4]), np.array([100, 4, 4])])
    assert positions[1].tolist() in ([0, 4, 0], [0, 0, 4]) and extent.max() == 2000


def test_single_volume_atlas_is_its_padded_island():
    res = (2, 3, 5)
    n = int(np.prod(res))
    L0 = np.arange(n * 3, dtype=float).reshape(n, 3) / 8.0
    at = atlas.build([("/V", res, L0, np.zeros((n, 3, 3)))])
    assert at.image.dtype == np.float32
    D, H, W, _ = at.image.shape
    # texture 0 holds L0 (and L1r.z = 0) in its island's interior
    lo, scale = at.entries[0][0]
    p = np.rint(lo * np.array([W, H, D])).astype(int)
    interior = at.image[p[2] : p[2] + res[2], p[1] : p[1] + res[1], p[0] : p[0] + res[0]]
    assert np.array_equal(interior[..., :3].reshape(-1, 3), L0) and np.all(interior[..., 3] == 0)
    assert np.allclose(scale * np.array([W, H, D]), res)


def test_one_island_of_odd_sizes_gives_the_exact_atlas_size():
    for res in [(2, 3, 5), (5, 3, 2), (3, 5, 2)]:
        n = int(np.prod(res))
        at = atlas.build([("/V", res, np.ones((n, 3)), np.ones((n, 3, 3)))])  # three equal textures
        D, H, W, _ = at.image.shape
        assert [W, H, D] == (np.array(res) + 2).tolist()  # one island, one voxel of padding


def test_half_float_edges(caplog):
    L0 = np.array([[atlas.HALF_MAX, 1.0, 2.0], [-1e6, np.nan, 0.5]])
    with caplog.at_level(logging.WARNING, logger="usdlightvol"):
        at = atlas.build([("/Edge", (1, 1, 1), L0[:1], np.zeros((1, 3, 3)))])
        assert at.clamped == [] and not caplog.records  # exactly HALF_MAX is representable
        at = atlas.build([("/Hot", (2, 1, 1), L0, np.zeros((2, 3, 3)))])
    assert at.clamped == ["/Hot"]
    msg = caplog.records[-1].getMessage()
    assert msg.startswith("/Hot: values beyond the half-float range") and msg.endswith("the .vdb keeps them exact")
    lo, _ = at.entries[0][0]
    D, H, W, _ = at.image.shape
    x, y, z = np.rint(lo * np.array([W, H, D])).astype(int)
    assert at.image[z, y, x + 1, :3].tolist() == [-atlas.HALF_MAX, 0.0, 0.5]  # clamped low, NaN -> 0
    assert at.image[z, y, x, 0] == atlas.HALF_MAX


def test_dedup_compares_stored_half_values_and_shapes():
    L0 = np.full((4, 3), 0.3)
    a = ("/A", (2, 2, 1), L0, np.zeros((4, 3, 3)))
    b = ("/B", (2, 2, 1), L0 * (1 + 1e-7), np.zeros((4, 3, 3)))  # equal once stored as half
    c = ("/C", (1, 2, 2), L0, np.zeros((4, 3, 3)))  # same bytes, another shape
    at = atlas.build([a, b, c])
    assert np.array_equal(at.entries[0][0][0], at.entries[1][0][0])
    assert not np.array_equal(at.entries[0][0][0], at.entries[2][0][0])
    D, H, W, _ = at.image.shape
    for k, res in ((0, (2, 2, 1)), (2, (1, 2, 2))):
        lo, scale = at.entries[k][0]
        assert np.allclose(scale * np.array([W, H, D]), res)


def test_untextures_keeps_leading_axes():
    rng = np.random.default_rng(0)
    L0 = rng.normal(size=(6, 3))
    L1 = rng.normal(size=(6, 3, 3))
    t = [x.reshape(2, 3, 4) for x in atlas.textures(L0, L1)]
    l0, l1 = atlas.untextures(*t)
    assert l0.shape == (2, 3, 3) and l1.shape == (2, 3, 3, 3)
    assert np.array_equal(l0.reshape(6, 3), L0) and np.array_equal(l1.reshape(6, 3, 3), L1)


def test_exr_header_names_channels_and_layout(tmp_path):
    at = atlas.build([("/V", (2, 1, 1), np.ones((2, 3)), np.zeros((2, 3, 3)))])
    path = str(tmp_path / "a.exr")
    atlas.write(path, at)
    spec = oiio.ImageInput.open(path).spec()
    assert tuple(spec.channelnames) == ("R", "G", "B", "A")
    assert spec.getattribute("compression") == "zip"
    names = {a.name: a.value for a in spec.extra_attribs}
    D, H, W, _ = at.image.shape
    assert tuple(names["usdlightvol:atlasSize"]) == (W, H, D)
    assert names["usdlightvol:layout"] == atlas.LAYOUT
    assert spec.height == H * D and spec.width == W


def test_read_and_write_errors_name_the_file(tmp_path):
    with pytest.raises(BakeError, match="missing.exr: cannot read atlas"):
        atlas.read(str(tmp_path / "missing.exr"))
    plain = str(tmp_path / "plain.exr")
    out = oiio.ImageOutput.create(plain)
    out.open(plain, oiio.ImageSpec(2, 2, 4, oiio.HALF))
    out.write_image(np.zeros((2, 2, 4), np.float32))
    out.close()
    with pytest.raises(BakeError, match="plain.exr: not a usdlightvol atlas"):
        atlas.read(plain)
    at = atlas.build([("/V", (1, 1, 1), np.ones((1, 3)), np.zeros((1, 3, 3)))])
    with pytest.raises(BakeError, match="nodir/a.exr: cannot write atlas"):
        atlas.write(str(tmp_path / "nodir" / "a.exr"), at)


def test_pack_of_no_boxes_is_an_empty_atlas():
    positions, extent = atlas.pack([])
    assert positions == [] and extent.shape == (3,) and np.array_equal(extent, [0, 0, 0])


def _no_overlaps(positions, sizes, extent):
    P, S = np.array(positions), np.array(sizes)
    assert np.all(P >= 0) and np.all(P + S <= extent) and np.all(extent <= atlas.MAX_AXIS)
    lo = np.maximum(P[:, None], P[None, :])
    hi = np.minimum((P + S)[:, None], (P + S)[None, :])
    overlap = np.all(hi > lo, axis=2)
    np.fill_diagonal(overlap, False)
    assert not overlap.any()


def test_many_boxes_are_shelf_packed_in_linear_time_without_overlaps():
    """Beyond GREEDY_MAX boxes (the greedy's cost is cubic: 1,000 one-voxel volumes took minutes)
    the shelves place them: 2,000 mixed boxes in well under a second, no overlap, a dense atlas."""
    import time

    rng = np.random.default_rng(3)
    sizes = [np.array(s) for s in rng.integers(3, 12, size=(2000, 3))]
    t = time.perf_counter()
    positions, extent = atlas.pack(sizes)
    assert time.perf_counter() - t < 1.0
    _no_overlaps(positions, sizes, extent)
    assert sum(int(np.prod(s)) for s in sizes) / np.prod(extent) > 0.5
    same = [np.array([3, 3, 3])] * (atlas.GREEDY_MAX + 1)  # one-voxel volumes, padded
    positions, extent = atlas.pack(same)
    _no_overlaps(positions, same, extent)
    assert 27 * len(same) / np.prod(extent) > 0.75


def test_the_shelves_keep_to_the_axis_limit():
    sizes = [np.array([atlas.MAX_AXIS, 1, 1])] * (atlas.GREEDY_MAX + 1)
    positions, extent = atlas.pack(sizes)
    _no_overlaps(positions, sizes, extent)
    with pytest.raises(BakeError, match="do not fit"):
        atlas.pack([np.array([atlas.MAX_AXIS + 1, 1, 1])] * (atlas.GREEDY_MAX + 1))
