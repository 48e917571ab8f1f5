"""Validity that tells a card from a wall (validity.py): closed prims by edge-manifold check,
open cards kept unless back faces surround the probe, closed blocks still found and filled."""

import numpy as np
import pytest
from pxr import UsdLux

import usdlightvol
from tests.support.bench import cases
from tests.support.scenes import cube, material, mesh, new_stage, place, quad, volume
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb
from usdlightvol.transport import validity

CUBE_FACES = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]


def _closed(stage):
    s = read_scene(stage)
    flags = validity.closed_triangles(s.vertices, s.triangles, s.prim_of)
    return {s.prim_paths[p]: bool(flags[s.prim_of == p].all()) for p in np.unique(s.prim_of)}


def test_closed_prims_by_edge_manifold_check():
    st = new_stage()
    cube(st, "/Box")
    pts = [(x, y, z) for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]
    mesh(st, "/Open", [np.add(p, (3, 0, 0)) for p in pts], CUBE_FACES[1:])  # no bottom
    mesh(st, "/Flipped", [np.add(p, (6, 0, 0)) for p in pts], [CUBE_FACES[0][::-1]] + CUBE_FACES[1:])
    split = [np.add(pts[i], (9, 0, 0)) for f in CUBE_FACES for i in f]  # 24 unshared points
    mesh(st, "/Split", split, [[4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3] for k in range(6)])
    quad(st, "/Card", (0, 3, 0), 0.5)
    two = [np.add(p, (12, 0, 0)) for p in pts] + [np.add(p, (14, 0, 0)) for p in pts]
    mesh(st, "/TwoBoxes", two, CUBE_FACES + [[i + 8 for i in f] for f in CUBE_FACES])
    assert _closed(st) == {
        "/Box": True,
        "/Open": False,
        "/Flipped": False,
        "/Split": True,
        "/Card": False,
        "/TwoBoxes": True,
    }


def test_inside_fraction_rule():
    closed = np.array([0.0, 0.15, 0.0, 0.0, 0.3])
    opened = np.array([0.45, 0.0, 0.55, 0.7, 0.4])
    got = validity.inside_fraction(closed, opened, 1.0 - closed - opened)
    assert got.tolist() == pytest.approx([0.0, 0.15, 0.0, 0.7, 0.7])
    assert validity.invalid_mask(got).tolist() == [False, True, False, True, True]
    # behind the cards: open back faces and almost no front face (the rest escapes)
    front = np.array([0.0, 0.05, 0.06, 0.0, 0.0])
    behind = validity.inside_fraction(np.zeros(5), np.array([0.45, 0.2, 0.2, 0.05, 0.0]), front)
    # some back face and almost no front face: behind the cards; open sky alone is no evidence
    b = validity.BEHIND
    assert behind.tolist() == pytest.approx([b, b, 0.0, b, 0.0])
    assert not validity.invalid_mask(behind).any()  # traced: light may reach them
    lit = np.array([[0.0, 0, 0], [0.2, 0.1, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]])
    assert validity.invalid_after(behind, lit).tolist() == [True, False, False, True, False]


def test_voxels_behind_single_sided_walls_are_invalid_and_filled_from_the_room(tmp_path):
    """Issue 24, item 2: a room of five single-sided cards (no ceiling) under a lamp, the volume
    drawn larger than it; the voxels outside see the walls' backs and the empty world: invalid
    and filled from the room (before: valid, L0 exactly 0, a black shell at run time)."""
    st = new_stage(str(tmp_path / "cards.usda"))
    grey = material(st, "/World/M", (0.5,) * 3)
    h = 1.0
    walls = {  # inward-facing single-sided quads
        "Floor": [(-h, 0, -h), (-h, 0, h), (h, 0, h), (h, 0, -h)],
        "West": [(-h, 0, -h), (-h, 2 * h, -h), (-h, 2 * h, h), (-h, 0, h)],
        "East": [(h, 0, -h), (h, 0, h), (h, 2 * h, h), (h, 2 * h, -h)],
        "North": [(-h, 0, -h), (h, 0, -h), (h, 2 * h, -h), (-h, 2 * h, -h)],
        "South": [(-h, 0, h), (-h, 2 * h, h), (h, 2 * h, h), (h, 0, h)],
    }
    for name, pts in walls.items():
        mesh(st, f"/World/{name}", pts, [[0, 1, 2, 3]], grey)
    place(UsdLux.SphereLight.Define(st, "/World/Lamp"), (0.0, 1.0, 0.0)).GetPrim().GetAttribute("inputs:radius").Set(
        0.1
    )
    volume(st, "/World/Vol", centre=(0, 1.0, 0), size=(3.0, 3.0, 3.0), resolution=(6, 6, 6))
    st.SetDefaultPrim(st.GetPrimAtPath("/World"))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "cards.usda"), samples=64)
    g = vdb.read(result.volumes[0].vdb_file)
    ijk = np.array([[x, y, z] for z in range(6) for y in range(6) for x in range(6)])
    centre = -1.5 + (ijk + 0.5) * 0.5 + np.array([0.0, 1.0, 0.0])
    outside = (np.abs(centre[:, 0]) > h) | (np.abs(centre[:, 2]) > h) | (centre[:, 1] < 0)
    inside = ~outside & (centre[:, 1] < 2 * h)
    valid = g["validity"] > 0.5
    # no valid voxel reads exactly 0 (some outside ones see into the room over the walls' tops)
    assert not np.any(valid & np.all(g["L0"] == 0, axis=1))
    assert (outside & ~valid).sum() > 100 and np.all(valid[inside]) and np.all(g["L0"][inside] > 0)
    assert np.all(g["L0"][outside].sum(axis=1) > 0)  # filled from the room: no black shell


def test_a_voxel_under_a_single_sided_card_keeps_its_light(tmp_path):
    got = {}
    for double in (False, True):
        src = cases.card_scene(tmp_path / f"card{int(double)}.usda", double)
        result = usdlightvol.bake(str(src), samples=256)
        g = vdb.read(result.volumes[0].vdb_file)
        got[double] = g
    single, double = got[False], got[True]
    centres = np.array([[x, y, z] for z in range(6) for y in range(3) for x in range(6)], float)
    world = (centres + 0.5) / (6, 3, 6) * (2, 1, 2) - (1, 0, 1)
    under = (np.abs(world[:, 0]) < 0.5) & (np.abs(world[:, 2]) < 0.5) & (world[:, 1] > 0.8)
    assert under.sum() == 4
    assert np.all(single["validity"] == 1.0) and np.all(double["validity"] == 1.0)
    ratio = single["L0"][under, 0] / double["L0"][under, 0]
    assert np.all(ratio >= 0.9), ratio


def test_voxels_inside_closed_blocks_are_found_and_filled(tmp_path):
    st = new_stage(str(tmp_path / "blocks.usda"))
    m = material(st, "/M", (0.5,) * 3, (1, 1, 1))
    cube(st, "/Room", size=4.0, inward=True, mat=m)
    cube(st, "/Solid", centre=(-0.9, -1.0, 0), size=1.9)  # one closed prim
    pts = [(x, y, z) for z in (-0.95, 0.95) for y in (-0.95, 0.95) for x in (-0.95, 0.95)]
    for k, f in enumerate(CUBE_FACES):  # six separate quads
        mesh(st, f"/Wall/Q{k}", [np.add(pts[i], (1.0, 1.0, 0)) for i in f], [[0, 1, 2, 3]])
    volume(st, "/Vol", size=(3.9, 3.9, 3.9), resolution=(6, 6, 6))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "blocks.usda"), samples=64)
    g = vdb.read(result.volumes[0].vdb_file)
    idx = np.array([[x, y, z] for z in range(6) for y in range(6) for x in range(6)], float)
    world = (idx + 0.5) / 6 * 3.9 - 1.95
    in_solid = np.all(np.abs(world - (-0.9, -1.0, 0)) < 0.95, axis=1)
    in_quads = np.all(np.abs(world - (1.0, 1.0, 0)) < 0.95, axis=1)
    assert in_solid.sum() > 0 and in_quads.sum() > 0
    invalid = g["validity"] == 0
    assert np.array_equal(invalid, in_solid | in_quads)
    assert result.volumes[0].invalid == int(invalid.sum())
    assert np.all(g["L0"][invalid] > 0.5)  # filled, not black


def test_open_bottomed_box_on_a_floor_is_found_above_a_tenth_of_its_height():
    """Buildings without a floor face standing on terrain: their back faces surround the probe."""
    from usdlightvol.transport.integrator import ProbeIntegrator
    from usdlightvol.transport.trace import Tracer

    st = new_stage()
    pts = [(x, y, z) for z in (-1, 1) for y in (0, 2) for x in (-1, 1)]
    mesh(st, "/OpenBox", pts, [f for f in CUBE_FACES if not all(pts[i][1] == 0 for i in f)])  # 5 faces
    quad(st, "/Floor", (0, 0, 0), 5.0)
    scene = read_scene(st)
    assert not _closed(st)["/OpenBox"]
    integ = ProbeIntegrator(scene, Tracer(scene.vertices, scene.triangles), 8)
    ys = np.array([0.25, 0.5, 1.0, 1.5, 1.9])
    probes = np.array([[x, y, 0.3] for y in ys for x in (0.0, 0.8)]) - scene.origin
    assert np.all(validity.invalid_mask(integ.backface_fraction(probes)))
    outside = np.array([[1.3, 0.5, 0.0], [0.0, 2.3, 0.0]]) - scene.origin
    assert not np.any(validity.invalid_mask(integ.backface_fraction(outside)))


def _gap_room(tmp_path, gap):
    """A lit closed room 4 m wide, an open floor quad at y = -1.8 - gap / 2 and a closed 0.8 m
    block standing gap above it; the volume's 13^3 voxels (0.3 m) have their lowest layer of
    centres at y = -1.8, in the gap under the block (3 x 3 of them) and 1 mm-ish over the floor."""
    st = new_stage(str(tmp_path / "gap.usda"))
    m = material(st, "/M", (0.6,) * 3)
    cube(st, "/Room", size=4.0, inward=True, mat=m)
    quad(st, "/Floor", (0.0, -1.8 - gap / 2, 0.0), 1.99, normal_axis=1, up=True, mat=m)
    cube(st, "/Piece", centre=(0.0, -1.8 + gap / 2 + 0.4, 0.0), size=0.8, mat=m)
    lamp = UsdLux.SphereLight.Define(st, "/Lamp")
    lamp.CreateRadiusAttr(0.1)
    lamp.CreateIntensityAttr(40.0)
    place(lamp, (1.0, 1.0, 1.0))
    volume(st, "/Vol", size=(3.9, 3.9, 3.9), resolution=(13, 13, 13))
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "gap.usda"), samples=64)
    g = vdb.read(result.volumes[0].vdb_file)
    idx = np.array([[x, y, z] for z in range(13) for y in range(13) for x in range(13)], float)
    world = (idx + 0.5) * 0.3 - 1.95
    low = np.isclose(world[:, 1], -1.8)
    under = low & np.all(np.abs(world[:, [0, 2]]) < 0.4, axis=1)
    return g, low, under


def test_voxels_squeezed_under_a_block_on_a_floor_are_filled_not_dark(tmp_path):
    """A chess piece on its board (issue 24, item 4): voxel centres in the 2 mm gap under a
    closed block read the gap's darkness; trilinear blending spread it as a halo onto the floor.
    They are now invalid (squeezed: validity.SQUEEZED) and filled from their neighbours, while
    the voxels the same height over the open floor keep their own light."""
    g, low, under = _gap_room(tmp_path, 0.002)
    assert under.sum() == 9 and low.sum() == 169
    valid = g["validity"] > 0.5
    assert not valid[under].any()
    assert valid[low & ~under].all()  # 1 mm over an open floor is not a gap
    floor = g["L0"][low & ~under].mean()
    assert np.all(g["L0"][under] > 0.2 * floor)  # filled from their neighbours (the gap itself is dark)


def test_squeeze_rule():
    near = np.array([0.0, 0.74, 0.75, 1.0])
    got = validity.inside_fraction(np.zeros(4), np.zeros(4), np.ones(4), near)
    assert got.tolist() == [0.0, 0.0, validity.SQUEEZED, validity.SQUEEZED]
    assert validity.invalid_mask(got).tolist() == [False, False, True, True]
    assert np.array_equal(validity.inside_fraction(np.zeros(4), np.zeros(4), np.ones(4)), np.zeros(4))


def test_the_two_pass_prepass_decides_as_the_full_one_with_fewer_rays(monkeypatch):
    """Open space is decided in PREPASS_FIRST directions, the rest in all PREPASS_RAYS: on a
    scene of every hard case (a closed block, a box of separate quads, a single-sided card, a
    volume reaching behind single-sided walls, a gap under a block) every voxel's decision
    (invalid, behind the cards, squeezed) is the full pre-pass's, for a fraction of its rays."""
    from usdlightvol.transport import integrator
    from usdlightvol.transport.trace import Tracer

    st = new_stage()
    m = material(st, "/M", (0.5,) * 3)
    for k, f in enumerate(CUBE_FACES):  # a room of six single-sided quads, the volume larger
        pts = [(x, y, z) for z in (-2, 2) for y in (-2, 2) for x in (-2, 2)]
        mesh(st, f"/Room/Q{k}", [pts[i] for i in f[::-1]], [[0, 1, 2, 3]], m)
    cube(st, "/Solid", centre=(-0.9, -1.0, 0), size=1.2)
    quad(st, "/Card", (1.0, 0.5, 1.0), 0.4)
    quad(st, "/Floor", (0.8, -1.5, -0.8), 0.6, normal_axis=1, up=True, mat=m)
    cube(st, "/Piece", centre=(0.8, -1.5 + 0.001 + 0.2, -0.8), size=0.4)
    volume(st, "/Vol", size=(4.6, 4.6, 4.6), resolution=(15, 15, 15))
    scene = read_scene(st)
    tracer = Tracer(scene.vertices, scene.triangles)
    integ = integrator.ProbeIntegrator(scene, tracer, 8, 0, 1)
    vol = scene.volumes[0]
    pts = vol.centres_world() - scene.origin

    def decide():
        r0 = tracer.rays
        f = integ.backface_fraction(pts, vol.voxel_edge)
        return np.stack([validity.invalid_mask(f), f == validity.BEHIND, f == validity.SQUEEZED]), tracer.rays - r0

    two, rays_two = decide()
    monkeypatch.setattr(integrator, "PREPASS_FIRST", integrator.PREPASS_RAYS)  # one pass of all directions
    one, rays_one = decide()
    assert np.array_equal(two, one)
    assert two[0].sum() > 0 and two[1].sum() > 0  # the hard cases are there
    assert rays_two < 0.6 * rays_one
