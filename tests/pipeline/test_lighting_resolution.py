"""resolutionMode "lighting": a pilot, a coarse grid and generated child volumes, end to end."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux

import usdlightvol
from usdlightvol import BakeError
from usdlightvol.numeric import refinement
from usdlightvol.scene.scene import read_scene
from usdlightvol.sh import LUMA
from usdlightvol.store import vdb
from usdlightvol.usd import schema
from usdlightvol.usd.author import cube, material, mesh, new_stage, volume

SAMPLES = 64
BUDGET = 768  # a quarter of the pilot's 3,072 voxels
LAMP = (1.3, 2.2, 1.2)
PILOT = (16, 12, 16)


def _hall(path, mode="lighting", budget=None, **attrs):
    """A 4 m x 3 m x 4 m room, a small bright lamp in one corner and a crate beside it; one
    volume over it at 16 x 12 x 16 (its grid as read: the pilot's)."""
    st = new_stage(str(path))
    grey = material(st, "/Hall/Grey", (0.6, 0.6, 0.6))
    st.DefinePrim("/Hall", "Xform")
    p = [(x, y, z) for z in (-2, 2) for y in (0, 3) for x in (-2, 2)]
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]  # inward
    mesh(st, "/Hall/Shell", p, faces, grey)
    cube(st, "/Hall/Crate", centre=(0.9, 0.3, 0.9), size=0.6, mat=grey)
    lamp = UsdLux.SphereLight.Define(st, "/Hall/Lamp")
    lamp.CreateRadiusAttr(0.05)
    lamp.CreateIntensityAttr(300.0)
    UsdGeom.XformCommonAPI(lamp).SetTranslate(LAMP)
    prim = volume(st, "/Hall/Volume", centre=(0, 1.5, 0), size=(3.9, 2.9, 3.9), resolution=PILOT)
    if mode is not None:
        prim.CreateAttribute(schema.RESOLUTION_MODE, Sdf.ValueTypeNames.Token).Set(mode)
    if budget is not None:
        prim.CreateAttribute(schema.VOXEL_BUDGET, Sdf.ValueTypeNames.Int).Set(budget)
    for name, (type_name, value) in attrs.items():
        prim.CreateAttribute(name, type_name).Set(value)
    st.GetRootLayer().Save()
    return path


# parent 8 x 6 x 8, a level-1 box over the lamp's octant and a level-2 box inside it, round the lamp
LAYOUT = refinement.Layout((8, 6, 8), [[((4, 3, 4), (8, 6, 8))], [((5, 4, 5), (8, 6, 8))]])


@pytest.fixture
def fixed_layout(monkeypatch):
    """The planner replaced by LAYOUT: the tests of the children's authoring, blending and
    engines do not depend on what the planner chooses (tests/numeric/test_refinement.py and
    test_the_planner_keeps_its_budget test that)."""
    monkeypatch.setattr(refinement, "plan", lambda *a, **k: LAYOUT)


def _grid(src, dst, res):
    """A copy of the stage at dst with the volume at grid res."""
    shutil.copy(src, dst)
    layer = Sdf.Layer.FindOrOpen(str(dst))
    layer.GetAttributeAtPath("/Hall/Volume." + schema.RESOLUTION).default = Gf.Vec3i(*res)
    layer.Save()
    return dst


def _children(st: Usd.Stage, parent="/Hall/Volume"):
    return [p for p in st.GetPrimAtPath(parent).GetChildren() if schema.is_generated(p)]


@pytest.fixture(scope="module")
def baked(tmp_path_factory):
    folder = tmp_path_factory.mktemp("lighting")
    src = _hall(folder / "hall.usda", budget=BUDGET)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(refinement, "plan", lambda *a, **k: LAYOUT)
        r = usdlightvol.bake(str(src), output=str(folder / "lit.usda"), samples=SAMPLES, probes=False)
    return folder, r


def test_the_planner_keeps_its_budget(tmp_path):
    """Unpatched: the layout the planner chooses fits the budget and is what the bake made and
    reports (parent grid, children, voxels)."""
    src = _hall(tmp_path / "hall.usda", budget=BUDGET)
    r = usdlightvol.bake(str(src), output=str(tmp_path / "lit.usda"), samples=8, probes=False)
    (lay,) = r.layouts
    assert lay["pilot"] == list(PILOT) and lay["voxels"] <= BUDGET and lay["budget"] == BUDGET
    assert sum(v.voxels for v in r.volumes) == lay["voxels"] and len(r.volumes) == 1 + lay["children"]
    assert r.volumes[0].resolution == tuple(lay["parent"]) and 0 < lay["predicted_error"] < 1


def test_children_refine_the_lamp_within_the_budget(baked):
    folder, r = baked
    st = Usd.Stage.Open(str(folder / "lit.usda"))
    kids = _children(st)
    assert kids, r.layouts
    (lay,) = r.layouts
    assert lay["pilot"] == list(PILOT) and lay["voxels"] == LAYOUT.voxels and lay["children"] == len(kids) == 2
    assert sum(v.voxels for v in r.volumes) == lay["voxels"]
    parent = st.GetPrimAtPath("/Hall/Volume")
    assert tuple(parent.GetAttribute(schema.BAKED_RESOLUTION).Get()) == tuple(lay["parent"])
    xf = UsdGeom.XformCache()
    to_parent = np.linalg.inv(np.array(xf.GetLocalToWorldTransform(parent)))
    lamp_in_a_child = False
    for kid in kids:
        assert kid.GetTypeName() == "Xform" and schema.has_light_volume_api(kid)
        world = np.array(xf.GetLocalToWorldTransform(kid))
        corners = np.array([[x, y, z, 1] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
        local = corners @ world @ to_parent
        # inside its parent, or one of its own voxels beyond a face of it (no fade at the walls)
        res = np.array(kid.GetAttribute(schema.RESOLUTION).Get())
        beyond = np.max(np.abs(local[:, :3]), axis=0) - 0.5
        voxel = (np.max(local[:, :3], axis=0) - np.min(local[:, :3], axis=0)) / res
        assert np.all((np.abs(beyond) < 1e-9) | (beyond < -1e-9) | (np.abs(beyond - voxel) < 1e-9))
        lamp_local = np.array([*LAMP, 1.0]) @ np.linalg.inv(world)
        lamp_in_a_child |= bool(np.all(np.abs(lamp_local[:3]) <= 0.5))
        # each child is a baked volume of its own: VDB, atlas islands, stats and error estimate
        assert kid.GetAttribute(schema.VDB_FILE).Get().resolvedPath
        assert kid.GetAttribute(schema.STAT_ERROR_L0).Get() > 0
        assert kid.GetAttribute(schema.SMOOTH_BLENDING).Get() > 0
        data = vdb.read(kid.GetAttribute(schema.VDB_FILE).Get().resolvedPath)
        assert tuple(data["resolution"]) == tuple(kid.GetAttribute(schema.RESOLUTION).Get())
    assert lamp_in_a_child


def test_children_take_their_parents_runtime_inputs(baked):
    folder, _ = baked
    st = Usd.Stage.Open(str(folder / "lit.usda"))
    pts = np.array([LAMP]) + np.array([[0.3, 0.1, 0.2], [-0.25, 0.2, 0.3], [-5.0, 0.0, 0.0]])
    before = usdlightvol.evaluate(st, pts, [[0, 1, 0]] * 3)
    st.GetPrimAtPath("/Hall/Volume").CreateAttribute(schema.INTENSITY, Sdf.ValueTypeNames.Float).Set(2.0)
    after = usdlightvol.evaluate(st, pts, [[0, 1, 0]] * 3)
    assert np.allclose(after, 2.0 * before, rtol=1e-6)


def test_a_moved_volume_moves_its_children(baked):
    folder, _ = baked
    st = Usd.Stage.Open(str(folder / "lit.usda"))
    rng = np.random.default_rng(1)
    pts = np.array(LAMP) + rng.uniform(-0.6, 0.6, (200, 3))
    n = rng.normal(size=(200, 3))
    before = usdlightvol.evaluate(st, pts, n)
    hall = UsdGeom.Xform(st.GetPrimAtPath("/Hall"))
    hall.AddTranslateOp().Set(Gf.Vec3d(100.0, -3.0, 7.0))
    after = usdlightvol.evaluate(st, pts + [100.0, -3.0, 7.0], n)
    assert np.allclose(after, before, rtol=1e-5, atol=1e-7)


@pytest.mark.slow
def test_the_children_agree_with_a_fine_bake(tmp_path, fixed_layout):
    """Against a 32 x 24 x 32 bake, per point relative error of E (luminance, the benchmark's
    floor): within 1 m of the lamp the layout's children (LAYOUT: an 8 x 6 x 8 parent, boxes
    over the lamp 2x and 4x finer) are at least 2x closer than the parent alone, and closer
    than the pilot's own 16 x 12 x 16 grid; children placed, scaled, ordered or blended wrongly
    fail this (a level-2 box that sorted after its level-1 box measured 0.110 against 0.057)."""
    src = _hall(tmp_path / "hall.usda", mode=None)
    ref = tmp_path / "ref.usda"
    usdlightvol.bake(str(_grid(src, tmp_path / "fine.usda", (32, 24, 32))), output=str(ref), samples=256, probes=False)
    usdlightvol.bake(str(src), output=str(tmp_path / "u.usda"), samples=256, probes=False)
    usdlightvol.bake(str(src), output=str(tmp_path / "l.usda"), samples=256, probes=False, resolution_mode="lighting")
    alone = Usd.Stage.Open(str(tmp_path / "l.usda"))
    alone.SetEditTarget(alone.GetSessionLayer())
    for kid in _children(alone):
        kid.SetActive(False)
    rng = np.random.default_rng(5)
    d = rng.normal(size=(3000, 3))
    pts = np.array(LAMP) + d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.15, 1.0, (3000, 1))
    pts = pts[np.all(np.abs(pts - [0.0, 1.5, 0.0]) < [1.85, 1.35, 1.85], axis=1)]
    n = rng.normal(size=pts.shape)
    want = usdlightvol.evaluate(str(ref), pts, n) @ LUMA

    def err(stage):
        got = usdlightvol.evaluate(stage, pts, n) @ LUMA
        return float(np.mean(np.abs(got - want) / np.maximum(np.abs(want), 0.05 * np.abs(want).mean())))

    lit, parent, pilot = err(str(tmp_path / "l.usda")), err(alone), err(str(tmp_path / "u.usda"))
    print(f"within 1 m of the lamp: children {lit:.3f}, parent alone {parent:.3f}, the pilot's grid {pilot:.3f}")
    assert lit < 0.5 * parent
    assert lit < pilot


def test_rebake_in_place_replaces_the_children(tmp_path, fixed_layout):
    src = _hall(tmp_path / "hall.usda", budget=BUDGET)
    usdlightvol.bake(str(src), samples=16, probes=False)
    st = Usd.Stage.Open(str(src))
    first = {str(p.GetPath()) for p in _children(st)}
    assert first
    assert [v.path for v in read_scene(st).volumes] == ["/Hall/Volume"]  # the children are never inputs
    st.GetPrimAtPath("/Hall/Volume").GetAttribute(schema.RESOLUTION_MODE).Set("uniform")
    st.GetRootLayer().Save()
    r = usdlightvol.bake(str(src), samples=16, probes=False)
    assert [v.path for v in r.volumes] == ["/Hall/Volume"] and not r.layouts
    st = Usd.Stage.Open(str(src))
    assert _children(st) == []
    assert tuple(st.GetPrimAtPath("/Hall/Volume").GetAttribute(schema.BAKED_RESOLUTION).Get()) == PILOT


def test_a_second_lighting_bake_keeps_what_is_unchanged(tmp_path, fixed_layout):
    src = _hall(tmp_path / "hall.usda", budget=BUDGET)
    r1 = usdlightvol.bake(str(src), samples=16, probes=False)
    r2 = usdlightvol.bake(str(src), samples=16, probes=False)
    assert [v.path for v in r1.volumes] == [v.path for v in r2.volumes]
    assert not any(v.baked for v in r2.volumes), [v.reason for v in r2.volumes]


@pytest.mark.parametrize(
    "name, type_name, value, match",
    [
        (
            schema.RESOLUTION_MODE,
            Sdf.ValueTypeNames.Token,
            "adaptive",
            "resolutionMode must be one of uniform, lighting",
        ),
        (schema.VOXEL_BUDGET, Sdf.ValueTypeNames.Int, -5, "voxelBudget must be >= 0"),
        (schema.TARGET_RUNTIME_ERROR, Sdf.ValueTypeNames.Float, 2.0, r"targetRuntimeError must be in \[0, 1\)"),
        (schema.ADDITIVE, Sdf.ValueTypeNames.Bool, True, "lighting. is for regular volumes"),
    ],
)
def test_bad_inputs_name_the_prim(tmp_path, name, type_name, value, match):
    src = _hall(tmp_path / "hall.usda", **{name: (type_name, value)})
    before = src.read_bytes()
    with pytest.raises(BakeError, match=f"/Hall/Volume: .*{match}"):
        usdlightvol.bake(str(src), samples=8)
    assert src.read_bytes() == before


def test_the_bake_option_overrides_every_volume(tmp_path):
    src = _hall(tmp_path / "hall.usda", mode=None)
    r = usdlightvol.bake(
        str(src), output=str(tmp_path / "a.usda"), samples=8, probes=False, resolution_mode="lighting", voxel_budget=900
    )
    assert r.layouts and r.layouts[0]["budget"] == 900 and r.layouts[0]["voxels"] <= 900
    r = usdlightvol.bake(str(src), output=str(tmp_path / "b.usda"), samples=8, probes=False, resolution_mode="uniform")
    assert not r.layouts and [v.resolution for v in r.volumes] == [PILOT]
    with pytest.raises(BakeError, match="resolution_mode must be one of uniform, lighting"):
        usdlightvol.bake(str(src), samples=8, resolution_mode="fine")


def test_a_farm_bake_makes_the_same_layout_and_numbers(tmp_path, fixed_layout):
    distributed = pytest.importorskip("distributed", reason="./dev installs dask[distributed] (usdlightvol[farm])")
    (tmp_path / "local").mkdir()
    (tmp_path / "farm").mkdir()
    _hall(tmp_path / "local" / "hall.usda", budget=BUDGET)
    shutil.copy(tmp_path / "local" / "hall.usda", tmp_path / "farm" / "hall.usda")
    r1 = usdlightvol.bake(str(tmp_path / "local" / "hall.usda"), samples=64, probes=False)
    lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with distributed.Client(lc) as client:
            r2 = usdlightvol.bake(str(tmp_path / "farm" / "hall.usda"), samples=64, probes=False, scheduler=client)
    finally:
        lc.close()
    assert r1.layouts == [dict(r2.layouts[0], pilot_seconds=r1.layouts[0]["pilot_seconds"])]
    assert [v.path for v in r1.volumes] == [v.path for v in r2.volumes] and len(r1.volumes) > 1
    for v1, v2 in zip(r1.volumes, r2.volumes):
        a, b = vdb.read(v1.vdb_file), vdb.read(v2.vdb_file)
        assert np.array_equal(a["L0"], b["L0"]) and np.array_equal(a["L1"], b["L1"]), v1.path


def test_a_budget_of_the_wrong_type_is_refused(tmp_path):
    src = _hall(tmp_path / "hall.usda")
    text = src.read_text()
    src.write_text(
        text.replace(
            "uniform token lightVolume:resolutionMode",
            'string lightVolume:voxelBudget = "lots"\n        uniform token lightVolume:resolutionMode',
        )
    )
    with pytest.raises(
        BakeError, match="/Hall/Volume: lightVolume:voxelBudget is authored as string; the schema declares int"
    ):
        usdlightvol.bake(str(src), samples=8)


def test_the_glsl_include_draws_the_children_as_evaluate_does(baked):
    """The exported lighting bake (parent and children) run through the GLSL include on
    llvmpipe: the same values as evaluate, at points in and around the children."""
    from tests.support import glsl_runner
    from usdlightvol.runtime import export as runtime

    try:
        ctx = glsl_runner.context()
    except Exception as e:  # no EGL / Mesa: say why
        pytest.skip(f"no headless OpenGL 4.3 context (Mesa llvmpipe via EGL): {type(e).__name__}: {e}")
    folder, _ = baked
    out = folder / "runtime.json"
    runtime.export(str(folder / "lit.usda"), out)
    rt = runtime.load(out)
    assert len(rt.data["volumes"]) > 1
    rng = np.random.default_rng(2)
    pts = np.concatenate(
        [np.array(LAMP) + rng.uniform(-0.8, 0.8, (3000, 3)), rng.uniform([-3.9, 0, -0.9], [3.9, 2, 0.9], (3000, 3))]
    )
    n = rng.normal(size=pts.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    want = usdlightvol.evaluate(str(folder / "lit.usda"), pts, n)
    got = glsl_runner.run_glsl(ctx, rt.data, rt.image, pts, n, "linear")
    ctx.release()
    # relative to the value, floored at 1% of the mean (E near 0 where L1 cancels L0: float32 rounding)
    rel = np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-2 * np.abs(want).mean())
    assert rel.max() < 1e-3


def test_info_reports_the_layout_and_its_cost(baked):
    from usdlightvol.views import report

    folder, _ = baked
    info = report.stage_info(str(folder / "lit.usda"), samples=16, measure=False)
    (vol,) = info["volumes"]  # the children are outputs, not volumes to bake
    assert vol["resolution_mode"] == "lighting" and vol["voxel_budget"] == BUDGET and vol["children"] == 2
    assert info["estimate"]["voxels"] == BUDGET and info["estimate"]["pilot_voxels"] == int(np.prod(PILOT))
    text = report.format_info(info)
    assert "a pilot at 16x12x16, then at most 768 voxels" in text and "3072 voxels at 64 samples" in text


def test_a_rebake_with_the_same_inputs_reuses_the_layout_without_a_pilot(tmp_path, monkeypatch):
    """The layout is recorded (lightVolume:stats:layout, with its key); a re-bake whose key is
    the same takes it without a pilot, and a new budget or --force makes a new one."""
    src = _hall(tmp_path / "hall.usda", budget=BUDGET)
    r1 = usdlightvol.bake(str(src), samples=16, probes=False)
    assert r1.layouts[0]["reused"] is False
    st = Usd.Stage.Open(str(src))
    rec = st.GetPrimAtPath("/Hall/Volume").GetAttribute("lightVolume:stats:layout").Get()
    del st
    assert '"key"' in rec and json.loads(rec)["parent"] == r1.layouts[0]["parent"]
    planned = []
    real_plan = refinement.plan
    monkeypatch.setattr(refinement, "plan", lambda *a, **k: planned.append(1) or real_plan(*a, **k))
    r2 = usdlightvol.bake(str(src), samples=16, probes=False)
    assert r2.layouts[0]["reused"] is True and r2.layouts[0]["pilot_seconds"] == 0.0 and not planned
    assert r2.layouts[0]["parent"] == r1.layouts[0]["parent"] and not any(v.baked for v in r2.volumes)
    r3 = usdlightvol.bake(str(src), samples=16, probes=False, force=True)
    assert r3.layouts[0]["reused"] is False and len(planned) == 1
    r4 = usdlightvol.bake(str(src), samples=16, probes=False, voxel_budget=BUDGET // 2)
    assert r4.layouts[0]["reused"] is False and len(planned) == 2
