"""The GLSL include executed on the CPU (Mesa llvmpipe, headless EGL) against evaluate.

Skips (with the reason) only when no OpenGL 4.3 context can be created; ./dev installs
Debian's Mesa (libegl1, libegl-mesa0, libgl1-mesa-dri), glslang-tools and moderngl, so here and
on CI it runs.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

import usdlightvol
from tests.support import glsl_runner  # noqa: E402
from tests.support.runtime_scenes import baked_overlap, baked_shadowed_rooms, room_points, two_room_points
from usdlightvol.runtime import export as runtime


@pytest.fixture(scope="module")
def gl():
    try:
        ctx = glsl_runner.context()
    except Exception as e:  # no EGL / Mesa: say why
        pytest.skip(f"no headless OpenGL 4.3 context (Mesa llvmpipe via EGL): {type(e).__name__}: {e}")
    yield ctx
    ctx.release()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    stage = baked_overlap(tmp_path_factory.mktemp("overlap"))
    out = stage.parent / "runtime.json"
    runtime.export(str(stage), out)
    return stage, runtime.load(out)


def _relative(got, want):
    """Per point: largest channel difference / largest channel magnitude of the reference."""
    return np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-6)


@pytest.mark.parametrize("mode", ["linear", "geomerics", "zh3"])
def test_glsl_matches_evaluate_on_10000_points(gl, exported, mode):
    stage, rt = exported
    pts, n = room_points(10_000, seed=7)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    got = glsl_runner.run_glsl(gl, rt.data, rt.image, pts, n, mode)
    rel = _relative(got, want)
    print(f"{mode}: GLSL ({gl.info['GL_RENDERER']}) vs evaluate, max relative {rel.max():.2e}, mean {rel.mean():.2e}")
    assert rel.max() < 1e-3
    # the volumes, the lights and the moved crate all take part in these points
    crate = rt.data["volumes"][1]
    local = np.column_stack([pts, np.ones(len(pts))]) @ np.array(crate["worldToLocal"]).reshape(4, 4)
    assert (np.abs(local[:, :3]) <= 0.5).all(axis=1).sum() > 50


@pytest.fixture(scope="module")
def shadowed(tmp_path_factory):
    stage = baked_shadowed_rooms(tmp_path_factory.mktemp("tworooms"))
    out = stage.parent / "runtime.json"
    runtime.export(str(stage), out)
    return stage, runtime.load(out)


def _shadow_coverage(rt, pts) -> tuple[int, int]:
    """(points where the blended masks darken the lamp below half, points in the doorway
    volume's fade zone, where two regular volumes' masks blend) of the shadowed export."""
    from usdlightvol.runtime import blend

    _, _, masks = blend.volume_sh(rt.volumes, [rt.image], pts, shadows=True)
    door = next(v for v in rt.volumes if v.path == "/TwoRooms/Doorway")
    local = pts @ door.world_to_local[:3, :3] + door.world_to_local[3, :3]
    inside = np.all(np.abs(local) <= 0.5, axis=1)
    m = blend.edge_mask(local, door.inv_edge)
    return int((masks[:, 0] < 0.5).sum()), int((inside & (m > 0.01) & (m < 0.99)).sum())


@pytest.mark.parametrize("mode", ["linear", "zh3"])
def test_glsl_matches_evaluate_with_baked_shadows(gl, shadowed, mode):
    """Two rooms, the lamp's light shadowed by the masks of two blended regular volumes and an
    additive one (whose mask is not used): 10,000 random points and normals."""
    stage, rt = shadowed
    pts, n = two_room_points(10_000, seed=9)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    got = glsl_runner.run_glsl(gl, rt.data, rt.image, pts, n, mode)
    rel = _relative(got, want)
    print(f"{mode} with shadows: GLSL vs evaluate, max relative {rel.max():.2e}, mean {rel.mean():.2e}")
    assert rel.max() < 1e-3
    dark, fading = _shadow_coverage(rt, pts)
    assert dark > 1000 and fading > 200  # the masks and their blend take part
    # and the same GLSL without the masks (slot -1) is far off: the check can fail
    data = dict(rt.data)
    data["pointLights"] = [dict(lt, shadowSlot=-1) for lt in rt.data["pointLights"]]
    assert _relative(glsl_runner.run_glsl(gl, data, rt.image, pts, n, mode), want).max() > 0.1


def test_glsl_sees_a_wrong_atlas_read(gl, exported):
    # the check can fail: a shifted island (one texel) is far outside the tolerance
    stage, rt = exported
    pts, n = room_points(2000, seed=8)
    want = usdlightvol.evaluate(str(stage), pts, n)
    data = dict(rt.data)
    data["volumes"] = [dict(v) for v in rt.data["volumes"]]
    room = data["volumes"][-1]
    room["uvwMin"] = [[u[0] + 1.0 / rt.image.shape[2], u[1], u[2]] for u in room["uvwMin"]]
    got = glsl_runner.run_glsl(gl, data, rt.image, pts, n, "linear")
    assert _relative(got, want).max() > 1e-2


def test_glsl_include_compiles_as_a_fragment_shader(tmp_path):
    assert shutil.which("glslangValidator"), "glslangValidator missing: ./dev setup installs Debian's glslang-tools"
    src = tmp_path / "t.frag"
    src.write_text(
        "#version 330\n" + runtime.GLSL_INCLUDE.read_text() + "in vec3 p; in vec3 nrm; out vec4 c;\n"
        "void main() { c = vec4(lv_irradiance(p, normalize(nrm), LV_MODE_ZH3), 1.0); }\n"
    )
    r = subprocess.run(["glslangValidator", str(src)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_glsl_point_light_models_match_pointlights(gl):
    # every runtime light model, the sheared rect (parallelogram) included, without volumes
    from usdlightvol.runtime import pointlights
    from usdlightvol.runtime.pointlights import PackedLight

    lights = [
        PackedLight("point", np.array([0.0, 2.0, 0.0]), np.array([5.0, 4.0, 3.0]), 6.0, size=0.1),
        PackedLight(
            "spot",
            np.array([1.0, 2.5, 0.5]),
            np.array([20.0, 20.0, 18.0]),
            7.0,
            direction=np.array([0.0, -1.0, 0.2]) / np.linalg.norm([0.0, -1.0, 0.2]),
            cos_cone=np.cos(np.radians(35.0)),
            cos_smooth=np.cos(np.radians(25.0)),
            size=0.05,
        ),
        PackedLight(
            "rect",
            np.array([-1.0, 1.5, 0.0]),
            np.array([3.0, 3.0, 3.5]),
            5.0,
            direction=np.array([1.0, 0.0, 0.0]),
            axis_u=np.array([0.0, 0.0, 0.4]),
            axis_v=np.array([0.0, 0.25, 0.0]),
        ),
        PackedLight(
            "rect",
            np.array([0.0, 3.0, -1.0]),
            np.array([2.0, 1.0, 1.0]),
            5.0,
            direction=np.array([0.0, -1.0, 0.0]),
            axis_u=np.array([0.3, 0.0, 0.0]),
            axis_v=np.array([0.15, 0.0, 0.2]),
        ),  # sheared: a parallelogram
        PackedLight(
            "disk",
            np.array([0.5, 0.5, 1.5]),
            np.array([4.0, 2.0, 1.0]),
            4.0,
            direction=np.array([0.0, 0.0, -1.0]),
            size=0.3,
            axis_u=np.array([0.3, 0.0, 0.0]),
            axis_v=np.array([0.0, 0.3, 0.0]),
        ),
    ]
    lights = [lt.quantised() for lt in lights]
    data = {
        "volumes": [],
        "additiveCount": 0,
        "additiveMaxOverdraw": 4,
        "pointLights": [
            {
                "path": f"/L{i}",
                "kind": lt.kind,
                "position": lt.position.tolist(),
                "color": lt.colour.tolist(),
                "rangeSquared": lt.range**2,
                "direction": lt.direction.tolist(),
                "cosConeAngle": lt.cos_cone,
                "cosSmoothStart": lt.cos_smooth,
                "size": lt.size,
                "axisU": lt.axis_u.tolist(),
                "axisV": lt.axis_v.tolist(),
            }
            for i, lt in enumerate(lights)
        ],
    }
    rng = np.random.default_rng(11)
    pts = rng.uniform([-2.0, 0.0, -2.0], [2.0, 3.0, 2.0], size=(10_000, 3))
    n = rng.normal(size=(10_000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    L0, L1 = pointlights.evaluate_lights(lights, pts, dtype=np.float64)
    want = L0 + np.einsum("pcj,pj->pc", L1, n)
    got = glsl_runner.run_glsl(gl, data, np.zeros((1, 1, 1, 4), np.float32), pts, n, "linear")
    assert np.abs(want).max() > 1.0
    rel = _relative(got, want)
    print(f"point light models: GLSL vs pointlights (float64), max relative {rel.max():.2e}")
    assert rel.max() < 1e-3


def _switched_off(stage, folder):
    """A layer over the baked overlap sample with the moved crate's volume at intensity 0 (and a
    hard edge, so that a black hole would show), and one with it deactivated (what skipping it
    must equal)."""
    from pxr import Sdf, Usd

    crate = Sdf.Path("/Overlap/Crate/Volume")  # the moved crate's volume (weight 2: over the others)
    out = []
    for name, edit in (("off.usda", "intensity"), ("gone.usda", "inactive")):
        layer = Sdf.Layer.CreateNew(str(folder / name))
        layer.subLayerPaths.append(str(stage))
        layer.Save()
        st = Usd.Stage.Open(str(folder / name))
        prim = st.GetPrimAtPath(crate)
        if edit == "intensity":  # and a hard edge: faded, the sample's crate barely shows (m <= 0.024)
            prim.CreateAttribute("lightVolume:intensity", Sdf.ValueTypeNames.Float).Set(0.0)
            prim.CreateAttribute("lightVolume:smoothBlending", Sdf.ValueTypeNames.Float).Set(0.0)
        else:
            prim.SetActive(False)
        st.GetRootLayer().Save()
        out.append(folder / name)
    return crate, out


def test_a_volume_at_intensity_zero_is_skipped_not_black(gl, exported, tmp_path):
    """As the reference system: a volume turned off (intensity 0) takes no part; where it lies
    the volumes below it show (evaluate and the GLSL include alike), not a black hole."""
    stage, _ = exported
    crate, (off, gone) = _switched_off(stage, tmp_path)
    pts, n = room_points(10_000, seed=7)
    want = usdlightvol.evaluate(str(gone), pts, n)
    assert np.allclose(usdlightvol.evaluate(str(off), pts, n), want, rtol=1e-6, atol=1e-9)
    runtime.export(str(off), tmp_path / "off.json")
    rt = runtime.load(tmp_path / "off.json")
    assert any(v["path"] == str(crate) and not any(v["color"]) for v in rt.data["volumes"])
    got = glsl_runner.run_glsl(gl, rt.data, rt.image, pts, n, "linear")
    # relative, floored at 1% of the mean: E near 0 (L1 cancelling L0) carries float32 rounding
    rel = np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-2 * np.abs(want).mean())
    assert rel.max() < 1e-3
    inside = np.abs(usdlightvol.evaluate(str(stage), pts, n) - want).max(axis=1) > 1e-6
    from usdlightvol.runtime.evaluate import evaluate_sh

    l0 = evaluate_sh(str(off), pts[inside])[0]
    assert inside.sum() > 50 and np.all(l0.max(axis=1) > 0)  # the crate's points lit by the others, not black
