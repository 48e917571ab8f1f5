"""Runs the shader includes on the CPU (Mesa llvmpipe, headless EGL, moderngl) for tests.

    values = run_glsl(ctx, export_dict, atlas_image, points, normals, mode)        # (N, 3) float32
    values = run_hlsl(ctx, hlsl_as_glsl(tmp), export_dict, atlas_image, ...)       # the HLSL include

The GLSL half (context, run_glsl: the include in a #version 430 compute shader, the atlas as a
half-float RGBA 3D texture, the std140 uniform block) is bench/glsl.py, shared with the benches;
here is the HLSL include, compiled to GLSL and run through the same dispatch.
"""

from __future__ import annotations

import numpy as np

from tests.support.bench import glsl
from usdlightvol.runtime import export as runtime

context = glsl.context
run_glsl = glsl.run_glsl

HLSL_MAIN = """#include "usdlightvol.hlsl"
StructuredBuffer<float4> points : register(t1);
StructuredBuffer<float4> normals : register(t2);
RWStructuredBuffer<float4> result : register(u0);
cbuffer Run : register(b1) { int4 run; };   // (mode, count, 0, 0)
[numthreads(64, 1, 1)]
void main(uint3 id : SV_DispatchThreadID) {
    if ((int)id.x >= run.y) return;
    result[id.x] = float4(lv_irradiance(points[id.x].xyz, normals[id.x].xyz, run.x), 0);
}
"""


def hlsl_as_glsl(folder) -> str:
    """The HLSL include in a compute shader, compiled by glslang's HLSL front end to SPIR-V and
    turned into GLSL 4.30 by spirv-cross (so that llvmpipe can execute what the HLSL means)."""
    import subprocess
    from pathlib import Path

    folder = Path(folder)
    src = folder / "lv.comp.hlsl"
    src.write_text(HLSL_MAIN)
    spv = folder / "lv.comp.spv"
    subprocess.run(
        [
            "glslangValidator",
            "-D",
            "-V",
            "-e",
            "main",
            "-S",
            "comp",
            f"-I{runtime.SHADER_DIR}",
            str(src),
            "-o",
            str(spv),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return subprocess.run(
        ["spirv-cross", "--version", "430", str(spv)], check=True, capture_output=True, text=True
    ).stdout


def run_hlsl(
    ctx, glsl_from_hlsl: str, data: dict, image: np.ndarray, points: np.ndarray, normals: np.ndarray, mode: str
) -> np.ndarray:
    """lv_irradiance of the HLSL include (via hlsl_as_glsl) at points / unit normals, (N, 3)."""

    def set_run(prog, n):
        run = ctx.buffer(np.array([runtime.MODE_CODES[mode], n, 0, 0], np.int32).tobytes())
        run.bind_to_uniform_block(1)
        prog["Run"].binding = 1
        return (run,)

    prog = ctx.compute_shader(glsl_from_hlsl)
    sampler = next(name for name in prog if "lv_atlas" in name)
    return glsl.dispatch(
        ctx, prog, sampler, data, image, points, normals, {"points": 1, "normals": 2, "result": 0}, set_run
    )
