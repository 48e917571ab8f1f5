"""The HLSL include compiled by a real compiler: glslang's HLSL front end (to SPIR-V)."""

from __future__ import annotations

import re
import shutil
import subprocess

import pytest

from usdlightvol.runtime import export as runtime

GLSLANG = shutil.which("glslangValidator")


@pytest.fixture(autouse=True)
def _tools():
    # not a skip: ./dev installs Debian's glslang-tools and spirv-cross, so a missing tool is a
    # broken set-up, and the HLSL must not go unchecked
    assert GLSLANG, "glslangValidator missing: ./dev setup installs Debian's glslang-tools"


FRAGMENT = """#include "usdlightvol.hlsl"
float4 main(float3 p : TEXCOORD0, float3 n : TEXCOORD1) : SV_Target {
    float3 nn = normalize(n);
    return float4(lv_irradiance(p, nn, LV_MODE_LINEAR) + lv_irradiance(p, nn, LV_MODE_GEOMERICS)
                  + lv_irradiance(p, nn, LV_MODE_ZH3), 1.0);
}
"""
COMPUTE = """#include "usdlightvol.hlsl"
StructuredBuffer<float4> points : register(t1);
RWStructuredBuffer<float4> result : register(u0);
[numthreads(64, 1, 1)]
void main(uint3 id : SV_DispatchThreadID) {
    result[id.x] = float4(lv_irradiance(points[id.x].xyz, float3(0, 1, 0), LV_MODE_ZH3), 0);
}
"""


def _compile(tmp_path, text, stage, *defines):
    src = tmp_path / f"t.{stage}.hlsl"
    src.write_text(text)
    cmd = [
        GLSLANG,
        "-D",
        "-V",
        "-e",
        "main",
        "-S",
        stage,
        f"-I{runtime.SHADER_DIR}",
        *[f"-D{d}" for d in defines],
        str(src),
        "-o",
        str(tmp_path / f"{stage}.spv"),
    ]
    return subprocess.run(cmd, capture_output=True, text=True)


@pytest.mark.parametrize("defines", [(), ("LV_HARDWARE_FILTER",), ("LV_MAX_VOLUMES=64", "LV_MAX_LIGHTS=8")])
def test_hlsl_fragment_compiles(tmp_path, defines):
    r = _compile(tmp_path, FRAGMENT, "frag", *defines)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "frag.spv").stat().st_size > 1000


def test_hlsl_compute_compiles(tmp_path):
    r = _compile(tmp_path, COMPUTE, "comp")
    assert r.returncode == 0, r.stdout + r.stderr


def test_hlsl_compiler_rejects_broken_code(tmp_path):
    r = _compile(tmp_path, FRAGMENT.replace("lv_irradiance(p, nn, LV_MODE_ZH3)", "lv_irradiance(p)"), "frag")
    assert r.returncode != 0  # the compile check can fail


def test_hlsl_and_glsl_define_the_same_functions():
    names = lambda text: set(re.findall(r"^\w+ (lv_\w+)\(", text, re.M))  # noqa: E731
    glsl, hlsl = names(runtime.GLSL_INCLUDE.read_text()), names(runtime.HLSL_INCLUDE.read_text())
    assert glsl == hlsl and "lv_irradiance" in glsl and len(glsl) > 15


@pytest.mark.parametrize("mode", ["linear", "geomerics", "zh3"])
def test_hlsl_executed_matches_evaluate(tmp_path_factory, mode):
    # the SPIR-V that glslang makes of the HLSL, as GLSL (spirv-cross), run on llvmpipe
    import numpy as np

    import usdlightvol
    from tests.support import glsl_runner
    from tests.support.runtime_scenes import baked_overlap, room_points

    assert shutil.which("spirv-cross"), "spirv-cross missing: ./dev setup installs Debian's spirv-cross"
    try:
        ctx = glsl_runner.context()
    except Exception as e:
        pytest.skip(f"no headless OpenGL 4.3 context (Mesa llvmpipe via EGL): {type(e).__name__}: {e}")
    stage = baked_overlap(tmp_path_factory.mktemp("overlap"))
    out = stage.parent / "runtime.json"
    runtime.export(str(stage), out)
    rt = runtime.load(out)
    pts, n = room_points(10_000, seed=9)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    got = glsl_runner.run_hlsl(
        ctx, glsl_runner.hlsl_as_glsl(tmp_path_factory.mktemp("hlsl")), rt.data, rt.image, pts, n, mode
    )
    ctx.release()
    rel = np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-6)
    print(f"{mode}: HLSL (glslang -> SPIR-V -> spirv-cross -> llvmpipe) vs evaluate, max relative {rel.max():.2e}")
    assert rel.max() < 1e-3


@pytest.mark.parametrize("mode", ["linear", "geomerics"])
def test_hlsl_executed_matches_evaluate_with_baked_shadows(tmp_path_factory, mode):
    # the shadowed two-room stage (two blended regular volumes' masks, an additive volume)
    import numpy as np

    import usdlightvol
    from tests.support import glsl_runner
    from tests.support.runtime_scenes import baked_shadowed_rooms, two_room_points

    assert shutil.which("spirv-cross"), "spirv-cross missing: ./dev setup installs Debian's spirv-cross"
    try:
        ctx = glsl_runner.context()
    except Exception as e:
        pytest.skip(f"no headless OpenGL 4.3 context (Mesa llvmpipe via EGL): {type(e).__name__}: {e}")
    stage = baked_shadowed_rooms(tmp_path_factory.mktemp("tworooms"))
    out = stage.parent / "runtime.json"
    runtime.export(str(stage), out)
    rt = runtime.load(out)
    assert any(lt["shadowSlot"] == 0 for lt in rt.data["pointLights"])
    pts, n = two_room_points(10_000, seed=10)
    want = usdlightvol.evaluate(str(stage), pts, n, mode=mode)
    program = glsl_runner.hlsl_as_glsl(tmp_path_factory.mktemp("hlsl"))
    got = glsl_runner.run_hlsl(ctx, program, rt.data, rt.image, pts, n, mode)
    unshadowed = dict(rt.data, pointLights=[dict(lt, shadowSlot=-1) for lt in rt.data["pointLights"]])
    off = glsl_runner.run_hlsl(ctx, program, unshadowed, rt.image, pts, n, mode)
    ctx.release()
    rel = np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-6)
    print(
        f"{mode} with shadows: HLSL (glslang -> SPIR-V -> spirv-cross -> llvmpipe) vs evaluate, "
        f"max relative {rel.max():.2e}"
    )
    assert rel.max() < 1e-3
    assert (np.abs(off - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-6)).max() > 0.1


def test_hlsl_skips_a_volume_at_intensity_zero(tmp_path_factory):
    """The HLSL include, executed, with the crate's volume at intensity 0: what evaluate gives
    with that volume deactivated (skipped, as the reference system does)."""
    import numpy as np

    import usdlightvol
    from tests.runtime.test_shader_glsl import _switched_off
    from tests.support import glsl_runner
    from tests.support.runtime_scenes import baked_overlap, room_points

    try:
        ctx = glsl_runner.context()
    except Exception as e:
        pytest.skip(f"no headless OpenGL 4.3 context (Mesa llvmpipe via EGL): {type(e).__name__}: {e}")
    stage = baked_overlap(tmp_path_factory.mktemp("overlap"))
    folder = tmp_path_factory.mktemp("off")
    _, (off, gone) = _switched_off(stage, folder)
    runtime.export(str(off), folder / "off.json")
    rt = runtime.load(folder / "off.json")
    pts, n = room_points(10_000, seed=9)
    want = usdlightvol.evaluate(str(gone), pts, n)
    got = glsl_runner.run_hlsl(
        ctx, glsl_runner.hlsl_as_glsl(tmp_path_factory.mktemp("hlsl")), rt.data, rt.image, pts, n, "linear"
    )
    ctx.release()
    rel = np.abs(got - want).max(axis=1) / np.maximum(np.abs(want).max(axis=1), 1e-2 * np.abs(want).mean())
    assert rel.max() < 1e-3
