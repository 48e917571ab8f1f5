"""Runs the GLSL include on the CPU (Mesa llvmpipe, headless EGL, moderngl) for the benches and
the shader tests (tests/support/glsl_runner.py adds the HLSL include, run through dispatch).

    values = run_glsl(context(), export_dict, atlas_image, points, normals, mode)   # (N, 3) float32

A compute shader (#version 430) includes usdlightvol/runtime/shaders/usdlightvol.glsl verbatim and
calls lv_irradiance(p, n, mode) per point; the atlas is uploaded as a half-float RGBA 3D
texture, the volumes and lights as the std140 uniform block of runtime.shader_buffers.
"""

from __future__ import annotations

import numpy as np

from usdlightvol.runtime import export as runtime

MAX_VOLUMES = 32
MAX_LIGHTS = 32

_MAIN = """
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Points { vec4 points[]; };
layout(std430, binding = 1) readonly buffer Normals { vec4 normals[]; };
layout(std430, binding = 2) writeonly buffer Result { vec4 result[]; };
uniform int lv_mode;
uniform int lv_n;
void main() {
    int i = int(gl_GlobalInvocationID.x);
    if (i >= lv_n) return;
    result[i] = vec4(lv_irradiance(points[i].xyz, normals[i].xyz, lv_mode), 0.0);
}
"""


def context():
    """A headless llvmpipe context (raises if EGL / Mesa is not there)."""
    import moderngl

    return moderngl.create_standalone_context(backend="egl", require=430)


def source() -> str:
    return (
        "#version 430\n"
        + f"#define LV_MAX_VOLUMES {MAX_VOLUMES}\n#define LV_MAX_LIGHTS {MAX_LIGHTS}\n"
        + runtime.GLSL_INCLUDE.read_text()
        + _MAIN
    )


def _block(data: dict) -> bytes:
    """The LVData uniform block (std140) for an export's data."""
    vols, lights = runtime.shader_buffers(data)
    assert len(data["volumes"]) <= MAX_VOLUMES and len(data["pointLights"]) <= MAX_LIGHTS
    block = np.zeros(4 + (MAX_VOLUMES * runtime.VOLUME_VEC4S + MAX_LIGHTS * runtime.LIGHT_VEC4S) * 4, np.float32)
    block[:4] = np.array(
        [len(data["volumes"]), data["additiveCount"], data["additiveMaxOverdraw"], len(data["pointLights"])], np.int32
    ).view(np.float32)
    block[4 : 4 + vols.size] = vols.ravel()
    off = 4 + MAX_VOLUMES * runtime.VOLUME_VEC4S * 4
    block[off : off + lights.size] = lights.ravel()
    return block.tobytes()


def dispatch(
    ctx,
    prog,
    sampler: str,
    data: dict,
    image: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    slots: dict,
    set_run,
) -> np.ndarray:
    """Upload the atlas (half floats, nearest: the include filters) and the block, run `prog`
    (its storage-buffer bindings in `slots`; set_run(prog, n) sets its run parameters and
    returns what to release after), read back (N, 3)."""
    import moderngl

    D, H, W, _ = image.shape
    tex = ctx.texture3d((W, H, D), 4, data=np.ascontiguousarray(image.astype(np.float16)).tobytes(), dtype="f2")
    tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
    tex.use(0)
    prog[sampler] = 0
    ubo = ctx.buffer(_block(data))
    ubo.bind_to_uniform_block(0)
    prog["LVData"].binding = 0
    n = len(points)
    pb = ctx.buffer(np.column_stack([points, np.ones(n)]).astype(np.float32).tobytes())
    nb = ctx.buffer(np.column_stack([normals, np.zeros(n)]).astype(np.float32).tobytes())
    out = ctx.buffer(reserve=n * 16)
    pb.bind_to_storage_buffer(slots["points"])
    nb.bind_to_storage_buffer(slots["normals"])
    out.bind_to_storage_buffer(slots["result"])
    extra = set_run(prog, n)
    prog.run(group_x=(n + 63) // 64)
    ctx.finish()
    res = np.frombuffer(out.read(), np.float32).reshape(n, 4)[:, :3].copy()
    for obj in (pb, nb, out, ubo, tex, prog, *extra):
        obj.release()
    return res


def run_glsl(ctx, data: dict, image: np.ndarray, points: np.ndarray, normals: np.ndarray, mode: str) -> np.ndarray:
    """lv_irradiance of the GLSL include at points / unit normals, (N, 3) float32."""

    def set_run(prog, n):
        prog["lv_mode"] = runtime.MODE_CODES[mode]
        prog["lv_n"] = n
        return ()

    return dispatch(
        ctx,
        ctx.compute_shader(source()),
        "lv_atlas",
        data,
        image,
        points,
        normals,
        {"points": 0, "normals": 1, "result": 2},
        set_run,
    )
