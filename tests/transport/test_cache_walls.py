"""The radiance cache never carries light through an occluder (issue 23, item 1): a cell's
points that cannot see each other are split into parts, each with its own anchor, and a lookup
takes the part whose anchor the point sees (none: the whole path).  Thin walls at many offsets
against the cache's grid, where the exact answer is 0."""

import tempfile
from pathlib import Path

import numpy as np
import pytest

from tests.support.bench import load
from tests.support.scenes import material, mesh, new_stage
from usdlightvol.scene.scene import read_scene
from usdlightvol.transport import radiance_cache as cache
from usdlightvol.transport.trace import Tracer

cache_leak = load("cache_leak")  # bench/cache_leak.py: two sealed rooms sharing a wall

UP = np.array([0.0, 1.0, 0.0])


def _floor_and_walls(xs, thickness=0.01):
    """A floor y = 0 over [-1, 1]^2 with 1 m tall walls x in [x, x + thickness] across it; the
    scene, a tracer, and a cache grid of 2 m cells (lift 0.5 m) whose cell [0, 2) in x and z
    holds them all (the bake frame's origin is at the geometry's centre)."""
    st = new_stage()
    grey = material(st, "/W/M", (0.5, 0.5, 0.5))
    mesh(st, "/W/Floor", [(-1, 0, -1), (1, 0, -1), (1, 0, 1), (-1, 0, 1)], [[3, 2, 1, 0]], grey)
    for i, x in enumerate(xs):
        cache_leak.box(st, f"/W/Wall{i}", (x, -0.01, -1.0), (x + thickness, 1.0, 1.0), grey)
    scene = read_scene(st)
    c = cache.RadianceCache.empty(2.0, np.full(3, -4.0), np.full(3, 4.0), 1)
    return scene, Tracer(scene.vertices, scene.triangles, scene.surface), c


def _on_floor(scene, c, xz, height=1e-4):
    p = np.array([[x, height, z] for x, z in xz]) - scene.origin
    n = np.tile(UP, (len(p), 1))
    q = c.keys_of(p, n)
    assert len(set(q.tolist())) == 1  # the premise: one position and normal key for all of them
    return p, n, q


def test_a_cell_without_an_occluder_is_one_part():
    scene, tracer, c = _floor_and_walls([])
    p, n, q = _on_floor(scene, c, [(0.2, 0.2), (0.4, 0.1), (0.7, 0.9), (0.9, 0.5)])
    part, keys, anchors = cache.split(tracer, q, p, n, c.lift)
    assert part.tolist() == [q[0]] * 4 and keys.tolist() == [q[0]]
    assert np.allclose(anchors, p[:1] + c.lift * UP)  # the first point, lifted


def test_a_wall_inside_a_cell_splits_it_and_lookups_take_the_side_they_see():
    scene, tracer, c = _floor_and_walls([0.5])
    p, n, q = _on_floor(scene, c, [(0.2, 0.2), (0.8, 0.3), (0.4, 0.9), (0.9, 0.6)])
    part, keys, anchors = cache.split(tracer, q, p, n, c.lift)
    assert (part - q[0]).tolist() == [0, 1, 0, 1]  # the first point anchors part 0, the first across part 1
    assert keys.tolist() == [q[0], q[0] + 1] and np.allclose(anchors, p[:2] + c.lift * UP)
    c.keys, c.anchors = keys, anchors
    look, nl, _ = _on_floor(scene, c, [(0.1, 0.6), (0.3, 0.1), (0.6, 0.5), (0.95, 0.95)], height=2e-4)
    assert (keys[c.lookup(look, nl, tracer)] - q[0]).tolist() == [0, 0, 1, 1]  # each side its own part
    # a point that sees neither anchor (inside the wall): not cached, its path is traced whole
    inside, ni, _ = _on_floor(scene, c, [(0.505, 0.5)], height=0.3)
    assert c.lookup(inside, ni, tracer).tolist() == [-1]


def test_more_sides_than_parts_leave_the_rest_uncached():
    """Five strips of floor between four walls in one cell: four parts; the fifth strip's points
    get no cell (their lookups take the whole path: unbiased)."""
    scene, tracer, c = _floor_and_walls([0.2, 0.4, 0.6, 0.8])
    p, n, q = _on_floor(scene, c, [(0.1, 0.5), (0.3, 0.5), (0.5, 0.5), (0.7, 0.5), (0.9, 0.5), (0.15, 0.2)])
    part, keys, _ = cache.split(tracer, q, p, n, c.lift)
    assert part[:4].tolist() == [q[0] + j for j in range(cache.PARTS)] and part[4] == -1 and part[5] == q[0]
    assert len(keys) == cache.PARTS


@pytest.mark.parametrize("thickness", [0.02, 0.1])
@pytest.mark.parametrize("wall", [-0.243, -0.071, 0.043])  # where the cache leaked most before
def test_a_dark_room_beside_a_lit_one_stays_exactly_dark(thickness, wall):
    """Two sealed rooms sharing a thin wall, a lamp in one: every valid voxel of the dark room
    is exactly 0 with the cache, as without it (before: up to 0.96% of the lit room's mean, a
    voxel up to 5.7%)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = cache_leak.two_rooms(Path(tmp), wall, thickness)
        import usdlightvol

        result = usdlightvol.bake(str(src), samples=16, seed=4)
        L0, lit, dark = cache_leak.sides(src, wall, thickness)
    assert result.volumes[0].rays > 0 and dark.sum() > 50 and L0[lit].mean() > 0.1
    assert np.all(L0[dark] == 0.0)
