"""Run with a Python that has the `bpy` module (tests/dcc/test_blender.py does): installs the
add-on as Blender installs an extension, builds a small scene with bpy, bakes it with the
add-on's operator and prints one JSON line describing what came back.

    python tests/dcc/blender_scene.py ADDON_ZIP OUT_DIR [--render PNG]
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import bpy


def install(zip_path: str) -> str:
    """The add-on installed from its zip into the user extension repository and enabled; its module."""
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    return "bl_ext.user_default.usdlightvol"


def scene() -> None:
    """A 4 m x 4 m x 3 m room (floor, ceiling, three walls), a red cube, a point light, and one
    light volume made by the add-on's own operator."""
    grey = bpy.data.materials.new("Grey")
    grey.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.6, 0.6, 0.6, 1)
    red = bpy.data.materials.new("Red")
    red.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.8, 0.1, 0.1, 1)
    # (location, rotation, scale): planes of 4 m, the walls 3 m high; the +x side open for the camera
    walls = [
        ((0, 0, 0), (0, 0, 0), (1, 1, 1)),
        ((0, 0, 3), (math.pi, 0, 0), (1, 1, 1)),
        ((0, 2, 1.5), (math.pi / 2, 0, 0), (1, 0.75, 1)),
        ((0, -2, 1.5), (-math.pi / 2, 0, 0), (1, 0.75, 1)),
        ((-2, 0, 1.5), (0, math.pi / 2, 0), (0.75, 1, 1)),
    ]
    for loc, rot, scale in walls:
        bpy.ops.mesh.primitive_plane_add(size=4, location=loc, rotation=rot)
        obj = bpy.context.active_object
        obj.scale = scale
        obj.data.materials.append(grey)
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(0.6, 0.4, 0.4))
    bpy.context.active_object.data.materials.append(red)
    light = bpy.data.lights.new("Lamp", "POINT")
    light.energy = 150.0
    light.shadow_soft_size = 0.1
    lamp = bpy.data.objects.new("Lamp", light)
    lamp.location = (-0.5, -0.5, 2.4)
    bpy.context.scene.collection.objects.link(lamp)
    bpy.context.scene.cursor.location = (0, 0, 1.5)
    bpy.ops.usdlightvol.add_volume(resolution=(6, 6, 4))
    vol = bpy.context.scene.objects["LightVolume"]
    vol.scale = (3.8, 3.8, 2.8)


def render(png: str) -> None:
    """A small Cycles (CPU) picture: the floor, the cube and the baked volume's L0 as glowing fog
    (walls and ceiling hidden, so the light field a runtime reads is what one sees)."""
    sc = bpy.context.scene
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    cam.location = (6.5, 0.0, 1.5)  # in front of the open +x side, looking along -x
    cam.rotation_euler = (math.radians(90), 0, math.radians(90))
    sc.camera = cam
    for obj in bpy.data.collections["Light Volumes (baked)"].objects:
        if obj.type != "VOLUME":
            obj.hide_render = True
            continue
        mat = bpy.data.materials.new("Baked L0")
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        nodes.clear()
        out = nodes.new("ShaderNodeOutputMaterial")
        vol = nodes.new("ShaderNodeVolumePrincipled")
        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_name = "L0"
        vol.inputs["Density"].default_value = 0.0
        vol.inputs["Emission Strength"].default_value = 0.4 / max(obj["usdlightvol_mean_L0"], 1e-6)
        links.new(attr.outputs["Color"], vol.inputs["Emission Color"])
        links.new(vol.outputs["Volume"], out.inputs["Volume"])
        obj.data.materials.append(mat)
    for obj in sc.objects:  # the room's walls and ceiling hidden: the baked light itself shows
        if obj.type == "MESH" and obj.name.startswith("Plane") and obj.location.z > 0.01:
            obj.hide_render = True
    sc.world = bpy.data.worlds.new("Black")
    sc.world.color = (0, 0, 0)
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = 16
    sc.render.resolution_x, sc.render.resolution_y = 480, 320
    sc.render.filepath = png
    bpy.ops.render.render(write_still=True)


def cancel(module: str, folder: Path) -> dict:
    """The add-on's run of the baker cancelled once tracing has begun (what Esc does in the UI):
    its error, exit code, seconds from the cancel to its end, and whether it wrote its layer."""
    import importlib
    import time

    addon = importlib.import_module(module)
    folder.mkdir(parents=True)
    run = addon._Run(addon.bridge_command(addon.export_scene(folder), folder / "baked", 16384, 0))
    t0 = time.time()
    while time.time() - t0 < 120:
        _, status = run.poll()
        if status.startswith("tracing"):
            break
        time.sleep(0.05)
    t1 = time.time()
    run.cancel()
    run.finish()
    return {
        "error": run.error,
        "code": run.proc.returncode,
        "seconds": time.time() - t1,
        "wrote": (folder / "baked" / "lit.usda").exists(),
    }


def flood(module: str) -> bool:
    """A baker that writes 1 MB of log lines before its result: the add-on still gets the result
    (stderr is drained as it comes; a full pipe would block the baker for ever)."""
    import importlib

    addon = importlib.import_module(module)
    code = "import sys, json\nfor i in range(20000): sys.stderr.write('warning: ' + 'x' * 40 + '\\n')\nprint(json.dumps({'result': {'volumes': []}}))"
    run = addon._Run([sys.executable, "-c", code])
    run.finish()
    return run.result == {"volumes": []} and len(run.stderr) == 20


def main() -> int:
    zip_path, out = sys.argv[1], Path(sys.argv[2])
    png = sys.argv[sys.argv.index("--render") + 1] if "--render" in sys.argv else None
    bpy.ops.wm.read_factory_settings(use_empty=True)
    module = install(zip_path)
    scene()
    result = bpy.ops.usdlightvol.bake(samples=64, seed=3, folder=str(out))
    vols = [o for o in bpy.data.collections["Light Volumes (baked)"].objects if o.type == "VOLUME"]
    report = {"module": module, "operator": sorted(result), "volumes": []}
    for o in vols:
        o.data.grids.load()
        report["volumes"].append(
            {
                "name": o.name,
                "prim": o["usdlightvol_prim"],
                "filepath": bpy.path.abspath(o.data.filepath),
                "grids": sorted(g.name for g in o.data.grids),
                "error_L0": o["usdlightvol_error_L0"],
            }
        )
    probes = [o for o in bpy.data.collections["Light Volumes (baked)"].objects if o.type == "MESH"]
    report["probes"] = [len(o.data.vertices) for o in probes]
    report["layer"] = bpy.context.scene.get("usdlightvol_layer")
    report["cancel"] = cancel(module, out / "cancelled")
    report["flood"] = flood(module)
    if png:
        render(png)
        report["render"] = png
    print("REPORT " + json.dumps(report), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
