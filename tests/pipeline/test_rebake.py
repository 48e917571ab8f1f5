"""Incremental re-bakes: inputs hashes, skipped volumes, --force, and what a light reaches."""

import json
from pathlib import Path

import numpy as np
from pxr import Gf, Usd, UsdGeom, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, new_stage, volume
from usdlightvol import cli
from usdlightvol.pipeline import rebake
from usdlightvol.pipeline.assembly import Recipe
from usdlightvol.scene.scene import read_scene
from usdlightvol.store import vdb


def _stage(path):
    st = new_stage(str(path))
    cube(st, "/World/Room", size=4.0, inward=True, mat=material(st, "/World/M", (0.6, 0.6, 0.6)))
    lamp = UsdLux.SphereLight.Define(st, "/World/Lamp")
    UsdGeom.XformCommonAPI(lamp).SetTranslate((0, 1.5, 0))
    lamp.CreateRadiusAttr(0.2)
    lamp.CreateIntensityAttr(20.0)
    # a light linked to volume A alone (no geometry): it cannot reach B, directly or by a bounce
    spot = UsdLux.SphereLight.Define(st, "/World/OnlyA")
    UsdGeom.XformCommonAPI(spot).SetTranslate((-1, 0, 0))
    spot.CreateRadiusAttr(0.1)
    spot.CreateIntensityAttr(5.0)
    link = UsdLux.LightAPI(spot.GetPrim()).GetLightLinkCollectionAPI()
    link.CreateIncludeRootAttr(False)
    link.CreateIncludesRel().AddTarget("/World/A")
    volume(st, "/World/A", centre=(-1, 0, 0), size=(1.5, 1.5, 1.5), resolution=(3, 3, 3))
    volume(st, "/World/B", centre=(1, 0, 0), size=(1.5, 1.5, 1.5), resolution=(4, 3, 2))
    st.GetRootLayer().Save()
    return path


def _bake(path, *extra):
    """CLI bake --json: path -> (baked, reason) per volume, and the parsed summary."""
    out = []
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(["bake", str(path), "--samples", "16", "--json", "-q", "--no-probes", *extra])
    assert code == 0, buf.getvalue()
    data = json.loads(buf.getvalue())
    out = {v["path"]: (v["baked"], v["reason"]) for v in data["volumes"]}
    return out, data


def _edit(path, fn):
    st = Usd.Stage.Open(str(path))
    fn(st)
    st.GetRootLayer().Save()


def test_unchanged_rebake_bakes_nothing_and_a_volume_change_rebakes_only_it(tmp_path):
    path = _stage(tmp_path / "s.usda")
    first, _ = _bake(path)
    assert first == {"/World/A": (True, "no earlier bake"), "/World/B": (True, "no earlier bake")}
    vdb_b = tmp_path / "s.World_B.vdb"
    before = vdb_b.read_bytes()
    again, data = _bake(path)
    assert again == {"/World/A": (False, "unchanged"), "/World/B": (False, "unchanged")}
    assert data["rays"] == 0 and data["voxels"] == 0
    assert vdb_b.read_bytes() == before
    st = Usd.Stage.Open(str(path))
    h = st.GetPrimAtPath("/World/B").GetAttribute(rebake.INPUTS_HASH).Get()
    assert isinstance(h, str) and len(h.split()[0]) == 64
    # the kept volume still carries its full results (the atlas was re-packed around it)
    assert st.GetPrimAtPath("/World/B").GetAttribute("lightVolume:stats:rays").Get() > 0

    _edit(path, lambda s: s.GetPrimAtPath("/World/B").GetAttribute("lightVolume:resolution").Set(Gf.Vec3i(2, 2, 2)))
    third, _ = _bake(path)
    assert third == {"/World/A": (False, "unchanged"), "/World/B": (True, "changed: volume")}
    assert vdb.read(str(vdb_b))["resolution"] == (2, 2, 2)

    forced, data = _bake(path, "--force")
    assert forced == {"/World/A": (True, "forced"), "/World/B": (True, "forced")}
    assert data["rays"] > 0


def test_a_changed_light_rebakes_what_it_reaches(tmp_path):
    path = _stage(tmp_path / "s.usda")
    _bake(path)
    _edit(path, lambda s: UsdLux.SphereLight(s.GetPrimAtPath("/World/OnlyA")).GetIntensityAttr().Set(9.0))
    only_a, _ = _bake(path)
    assert only_a == {"/World/A": (True, "changed: lights"), "/World/B": (False, "unchanged")}
    _edit(path, lambda s: UsdLux.SphereLight(s.GetPrimAtPath("/World/Lamp")).GetIntensityAttr().Set(30.0))
    both, _ = _bake(path)
    assert both == {"/World/A": (True, "changed: lights"), "/World/B": (True, "changed: lights")}
    # geometry reaches every volume (light bounces off it into any of them)
    _edit(path, lambda s: UsdGeom.XformCommonAPI(s.GetPrimAtPath("/World/Room")).SetTranslate((0, 0.1, 0)))
    geo, _ = _bake(path)
    assert geo == {"/World/A": (True, "changed: geometry"), "/World/B": (True, "changed: geometry")}
    # a settings change reaches all; an unchanged re-bake after it bakes nothing
    seeded, _ = _bake(path, "--seed", "3")
    assert all(v == (True, "changed: settings") for v in seeded.values())
    assert all(not b for b, _ in _bake(path, "--seed", "3")[0].values())


def _numbers(**options):
    """What the inputs hash digests of a bake with these options (the samples as used)."""
    opts = usdlightvol.BakeOptions(**options)
    return Recipe.from_options(opts).numbers(opts)


def test_hash_covers_what_the_bake_reads(tmp_path):
    """Independent of object identity (two reads hash alike); each part moves with its input."""
    path = _stage(tmp_path / "s.usda")
    opts = _numbers(samples=16)
    s1 = read_scene(Usd.Stage.Open(str(path)))
    s2 = read_scene(Usd.Stage.Open(str(path)))
    h1, h2 = rebake.volume_hashes(s1, opts), rebake.volume_hashes(s2, opts)
    assert {k: v.text() for k, v in h1.items()} == {k: v.text() for k, v in h2.items()}
    s2.albedo = s2.albedo * 0.5  # a material change
    h3 = rebake.volume_hashes(s2, opts)
    assert h3["/World/A"].parts["geometry"] != h1["/World/A"].parts["geometry"]
    assert h3["/World/A"].parts["lights"] == h1["/World/A"].parts["lights"]
    assert (
        rebake.volume_hashes(s1, _numbers(samples=32))["/World/A"].parts["settings"] != h1["/World/A"].parts["settings"]
    )
    for technique in ({"mis": False}, {"cache": False}, {"nee_alone": False}, {"spherical_rect_min_solid_angle": 1e9}):
        other = rebake.volume_hashes(s1, _numbers(samples=16, **technique))["/World/A"].parts["settings"]
        assert other != h1["/World/A"].parts["settings"], technique
    # the light linked to A alone is left out of B's lights part only
    only_a = next(light for light in s1.lights if light.path == "/World/OnlyA")
    geometry = list(s1.link_paths or s1.prim_paths)
    assert rebake.light_reaches(only_a, "/World/A", geometry)
    assert not rebake.light_reaches(only_a, "/World/B", geometry)


def test_live_stage_rebake_keeps_unchanged(tmp_path):
    st = Usd.Stage.Open(str(_stage(tmp_path / "s.usda")))
    r1 = usdlightvol.bake(st, samples=16, probes=False)
    assert all(v.baked for v in r1.volumes)
    r2 = usdlightvol.bake(st, samples=16, probes=False)
    assert [(v.baked, v.reason) for v in r2.volumes] == [(False, "unchanged")] * 2 and r2.rays == 0
    assert np.allclose([v.mean_L0 for v in r1.volumes], [v.mean_L0 for v in r2.volumes], rtol=1e-6)
    r3 = usdlightvol.bake(st, samples=16, probes=False, force=True)
    assert all(v.baked and v.reason == "forced" for v in r3.volumes)


def test_rebake_into_an_output_layer_keeps_unchanged_volumes(tmp_path):
    """bake IN -o OUT twice: the second reads the earlier results from OUT and keeps them."""
    path = _stage(tmp_path / "s.usda")
    out = tmp_path / "lit.usda"
    first, _ = _bake(path, "-o", str(out))
    assert all(b for b, _ in first.values())
    before = (tmp_path / "lit.World_A.vdb").read_bytes()
    again, data = _bake(path, "-o", str(out))
    assert again == {"/World/A": (False, "unchanged"), "/World/B": (False, "unchanged")} and data["rays"] == 0
    st = Usd.Stage.Open(str(out))
    a = st.GetPrimAtPath("/World/A")
    assert a.GetAttribute(rebake.INPUTS_HASH).Get() and a.GetAttribute("lightVolume:stats:rays").Get() > 0
    assert (tmp_path / "lit.World_A.vdb").read_bytes() == before
    assert Path(a.GetAttribute("lightVolume:vdb:file").Get().resolvedPath) == tmp_path / "lit.World_A.vdb"
    _edit(path, lambda s: UsdLux.SphereLight(s.GetPrimAtPath("/World/OnlyA")).GetIntensityAttr().Set(9.0))
    third, _ = _bake(path, "-o", str(out))
    assert third == {"/World/A": (True, "changed: lights"), "/World/B": (False, "unchanged")}
    assert Usd.Stage.Open(str(out)).GetPrimAtPath("/World/B").GetAttribute(rebake.INPUTS_HASH).Get()


def test_a_bake_by_an_older_integrator_is_not_kept(tmp_path, monkeypatch):
    """The baker part of the hash moves with rebake.TRANSPORT: after a change that bakes the
    same inputs to other numbers, an unchanged stage re-bakes instead of keeping stale values."""
    st = Usd.Stage.Open(str(_stage(tmp_path / "s.usda")))
    usdlightvol.bake(st, samples=16, probes=False)
    assert all(not v.baked for v in usdlightvol.bake(st, samples=16, probes=False).volumes)
    before = rebake.baker_digest()
    monkeypatch.setattr(rebake, "TRANSPORT", rebake.TRANSPORT + 1)
    assert rebake.baker_digest() != before
    again = usdlightvol.bake(st, samples=16, probes=False)
    assert all(v.baked and v.reason != "unchanged" for v in again.volumes)


def test_a_kept_volume_keeps_its_invalid_voxels(tmp_path):
    """A kept volume is read back with its validity grid: its stats (and the authored
    lightVolume:stats:invalidVoxels) still count the voxels inside the block (before: 0)."""
    path = _stage(tmp_path / "s.usda")
    _edit(path, lambda s: cube(s, "/World/Block", centre=(-1.0, 0.0, 0.0), size=0.9))
    _, first = _bake(path)
    _, again = _bake(path)
    n = {v["path"]: v["invalid"] for v in first["volumes"]}
    assert n["/World/A"] > 0
    assert {v["path"]: v["invalid"] for v in again["volumes"]} == n
    st = Usd.Stage.Open(str(path))
    assert st.GetPrimAtPath("/World/A").GetAttribute("lightVolume:stats:invalidVoxels").Get() == n["/World/A"]
