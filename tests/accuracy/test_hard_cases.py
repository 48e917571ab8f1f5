"""Hard cases: leaks, far-from-origin worlds, lights on probes, tiny lights, HDR, degenerate input."""

import errno
import os

import numpy as np
import pytest
from pxr import Usd, UsdLux

import usdlightvol
from tests.support.scenes import cube, material, mesh, new_stage, place, probe_sh, quad, volume
from usdlightvol import BakeError
from usdlightvol.store import vdb


def _two_rooms(stage, offset=(0.0, 0.0, 0.0), wall=0.01):
    """Two 2 m rooms side by side along x sharing a wall `wall` thick; a lamp in the left one."""
    o = np.asarray(offset, float)
    m = material(stage, "/M", (0.7, 0.7, 0.7))
    # each room is a closed inward box; the shared wall is the two facing faces `wall` apart
    cube(stage, "/Left", centre=o + (-1.0 - wall / 2, 0, 0), size=2.0, inward=True, mat=m)
    cube(stage, "/Right", centre=o + (1.0 + wall / 2, 0, 0), size=2.0, inward=True, mat=m)
    lamp = place(UsdLux.SphereLight.Define(stage, "/Lamp"), translate=tuple(o + (-1.0, 0.5, 0)))
    lamp.CreateRadiusAttr(0.1)
    lamp.CreateIntensityAttr(50.0)


def test_thin_wall_does_not_leak():
    st = new_stage()
    _two_rooms(st)
    voxel = 2.0 / 6
    lit = np.array([[-1.0, 0, 0], [-1.5, -0.5, 0.3]])
    dark = np.array([[voxel + 0.01, 0, 0], [1.0, 0, 0], [1.5, -0.5, 0.3]])  # > 1 voxel from the wall
    L0, _, _ = probe_sh(st, np.concatenate([lit, dark]), samples=1024)
    ratio = L0[2:, 0].max() / L0[:2, 0].min()
    assert ratio < 0.01, ratio


def test_far_from_origin_bakes_the_same():
    near, far = new_stage(), new_stage()
    _two_rooms(near)
    _two_rooms(far, offset=(50_000.0, 0.0, -50_000.0))
    pts = np.array([[-1.0, 0, 0], [-1.7, -0.9, 0.9], [-0.2, 0.9, -0.5]])
    a, a1, _ = probe_sh(near, pts, samples=512)
    b, b1, _ = probe_sh(far, pts + (50_000.0, 0.0, -50_000.0), samples=512)
    assert np.allclose(a, b, rtol=0.01)
    assert np.allclose(a1, b1, atol=0.01 * a.max())


def test_light_containing_or_touching_a_probe_is_finite():
    st = new_stage()
    s = place(UsdLux.SphereLight.Define(st, "/Sphere"), translate=(0, 0, 0))
    s.CreateRadiusAttr(0.5)
    p = place(UsdLux.SphereLight.Define(st, "/Point"), translate=(2, 0, 0))
    p.CreateTreatAsPointAttr(True)
    place(UsdLux.RectLight.Define(st, "/Rect"), translate=(4, 0, 0))
    pts = np.array([[0, 0, 0], [0.5, 0, 0], [2, 0, 0], [4, 0, 0], [4.2, 0.1, 0]])  # centre, surface, on point, on rect
    L0, L1, _ = probe_sh(st, pts, samples=64)
    assert np.all(np.isfinite(L0)) and np.all(np.isfinite(L1))
    plane = new_stage()
    place(UsdLux.RectLight.Define(plane, "/Rect"), translate=(4, 0, 0))
    L0p, _, _ = probe_sh(plane, [[4, 0, 0], [4.2, 0.1, 0], [9, 0, 0]], samples=64)
    assert np.all(L0p == 0.0)  # receivers in a RectLight's plane get nothing from it
    alone = new_stage()
    UsdLux.SphereLight.Define(alone, "/Sphere").CreateRadiusAttr(0.5)
    L0, _, _ = probe_sh(alone, [[0, 0, 0], [0.2, 0.1, 0]], samples=64)
    assert np.all(L0 == 0.0)  # inside a sphere light: it emits outward only


def test_tiny_bright_light_as_accurate_as_a_big_one():
    """2 mm and 10 cm rect lights of the same flux, 1 m away: both match the analytic L0."""
    for size in (0.002, 0.1):
        st = new_stage()
        light = place(UsdLux.RectLight.Define(st, "/R"), translate=(0, 1, 0), rotate=(-90, 0, 0))
        light.CreateWidthAttr(size)
        light.CreateHeightAttr(size)
        light.CreateIntensityAttr(1.0)
        light.CreateNormalizeAttr(True)  # same flux whatever the size
        L0, L1, _ = probe_sh(st, [[0, 0, 0]], samples=1024)
        omega = 4 * np.arcsin(size * size / np.sqrt((size**2 + 4) ** 2))
        assert L0[0, 0] == pytest.approx(omega / (size * size) / (4 * np.pi), rel=0.02)


@pytest.mark.slow
def test_albedo_099_enclosure_converges():
    st = new_stage()
    cube(st, "/Box", size=2.0, inward=True, mat=material(st, "/M", (0.99,) * 3, (1, 1, 1)))
    L0, _, res = probe_sh(st, [[0, 0, 0], [0.5, 0.2, -0.3]], samples=65536)
    assert np.allclose(L0, 100.0, rtol=0.02), L0


def test_hdr_values_stay_exact_in_vdb_and_clamped_in_atlas(tmp_path, caplog):
    st = new_stage(str(tmp_path / "hot.usda"))
    s = place(UsdLux.SphereLight.Define(st, "/Sun"), translate=(0, 0.4, 0))
    s.CreateRadiusAttr(0.05)
    s.CreateIntensityAttr(1e8)
    volume(st, "/Vol", size=(1, 1, 1), resolution=(2, 2, 2))
    st.GetRootLayer().Save()
    usdlightvol.bake(str(tmp_path / "hot.usda"), samples=16)
    grids = vdb.read(str(tmp_path / "hot.Vol.vdb"))
    assert grids["L0"].max() > 65504 and np.all(np.isfinite(grids["L0"]))
    stage = Usd.Stage.Open(str(tmp_path / "hot.usda"))
    vals = usdlightvol.evaluate(stage, [[0.25, 0.25, 0.25]], [[0, 1, 0]])
    assert np.all(np.isfinite(vals)) and vals.max() <= 2 * 65504
    assert any("/Vol" in r.message and "half-float" in r.message for r in caplog.records)


def test_degenerate_volumes_and_no_lights(tmp_path, caplog):
    st = new_stage(str(tmp_path / "d.usda"))
    volume(st, "/Thin", size=(2, 0.01, 2))  # resolution 1 on y
    v = volume(st, "/Mirrored", centre=(5, 0, 0), size=(-1, 1, 1), resolution=(2, 3, 1))
    mesh(st, "/Degenerate", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [[0, 1, 2]])
    st.GetRootLayer().Save()
    result = usdlightvol.bake(str(tmp_path / "d.usda"), samples=4)
    res = {v.path: v.resolution for v in result.volumes}
    assert res["/Thin"] == (6, 1, 6) and res["/Mirrored"] == (2, 3, 1)
    assert any("no lights" in w for w in result.warnings)
    for v in result.volumes:
        g = vdb.read(v.vdb_file)
        assert np.all(g["L0"] == 0) and g["grids"]["L0"].activeVoxelCount() == v.voxels


def test_absurd_size_is_refused_with_an_estimate():
    st = new_stage()
    volume(st, "/Huge", size=(10_000, 10_000, 10_000))  # 3/m -> 2.7e13 voxels
    with pytest.raises(BakeError, match=r"/Huge.*GB"):
        usdlightvol.scene.scene.read_scene(st)


def test_missing_sublayer_and_reference(tmp_path):
    (tmp_path / "a.usda").write_text("#usda 1.0\n(\n subLayers = [@./gone.usda@]\n)\n")
    with pytest.raises(BakeError, match="a.usda.*gone.usda"):
        usdlightvol.bake(str(tmp_path / "a.usda"))
    (tmp_path / "b.usda").write_text('#usda 1.0\ndef Xform "A" (references = @./nothere.usda@</X>) {}\n')
    st = usdlightvol.usd.stage.open_stage(str(tmp_path / "b.usda"))  # a missing reference: a warning
    assert any(
        w.startswith("/A: reference") and "nothere.usda" in w for w in usdlightvol.scene.scene.read_scene(st).warnings
    )
    with pytest.raises(BakeError, match="b.usda.*nothere.usda"):
        usdlightvol.usd.stage.open_stage(str(tmp_path / "b.usda"), strict=True)


def test_unsupported_light_type_warns(caplog):
    st = new_stage()
    quad(st, "/Glow", (0, 0, 0), 1.0)
    UsdLux.LightAPI.Apply(st.GetPrimAtPath("/Glow"))  # a mesh light: not supported yet
    scene = usdlightvol.scene.scene.read_scene(st)
    assert any("/Glow" in w and "not supported" in w for w in scene.warnings)


def _small(tmp_path):
    st = new_stage(str(tmp_path / "s.usda"))
    cube(st, "/Room", size=4.0, inward=True, mat=material(st, "/M", (0.5,) * 3, (1, 1, 1)))
    volume(st, "/Vol", size=(3, 3, 3), resolution=(12, 12, 12))
    st.GetRootLayer().Save()
    return tmp_path / "s.usda"


def test_full_disk_is_a_clean_error(tmp_path, monkeypatch):
    src = _small(tmp_path)
    before = src.read_bytes()
    names = sorted(os.listdir(tmp_path))

    real = os.replace

    def full(a, b, *args, **kw):  # full only in the bake's folder (numba writes its cache elsewhere)
        if os.path.dirname(os.path.abspath(b)) == str(tmp_path):
            raise OSError(errno.ENOSPC, "No space left on device", str(b))
        return real(a, b, *args, **kw)

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(BakeError, match="No space left"):
        usdlightvol.bake(str(src), samples=4)
    assert src.read_bytes() == before and sorted(os.listdir(tmp_path)) == names


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write into read-only folders")
def test_read_only_output_folder(tmp_path):
    src = _small(tmp_path)
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    with pytest.raises(BakeError, match="not writable"):
        usdlightvol.bake(str(src), output=str(out / "o.usda"), samples=4)


# Ctrl-C during a CLI bake: tests/api/test_interrupt.py


def test_small_triangles_survive_far_from_the_origin():
    """A finely tessellated 4 cm quad 50 km away keeps all its triangles."""
    for x in (0.0, 50_000.0):
        st = new_stage()
        n = 8
        g = np.linspace(0.0, 0.04, n + 1)
        pts = [(x + a, 0.0, b) for b in g for a in g]
        faces = [
            [j * (n + 1) + i, (j + 1) * (n + 1) + i, (j + 1) * (n + 1) + i + 1, j * (n + 1) + i + 1]
            for j in range(n)
            for i in range(n)
        ]
        mesh(st, "/Fine", pts, faces)
        assert len(usdlightvol.scene.scene.read_scene(st).triangles) == 2 * n * n
