"""Validity that tells a card from a wall (validity.py): closed prims by edge-manifold check,
open cards kept unless back faces surround the probe, closed blocks still found and filled."""

import numpy as np
import pytest

import usdlightvol
from tests.support.bench import cases
from tests.support.scenes import cube, material, mesh, new_stage, quad, volume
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
    got = validity.inside_fraction(closed, opened)
    assert got.tolist() == pytest.approx([0.0, 0.15, 0.0, 0.7, 0.7])
    assert validity.invalid_mask(got).tolist() == [False, True, False, True, True]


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
