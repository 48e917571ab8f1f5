"""usdlightvol for Blender: mark Empties as light volumes, bake the scene, see the result.

A light volume is an Empty (display type Cube, display size 0.5, so its cube is the unit cube
[-0.5, 0.5]^3 the baker uses) with the custom property `light_volume` = True and, optionally,
`light_volume_resolution` (three ints; without it, 3 voxels per metre).  "Bake Light Volumes"
exports the scene with `bpy.ops.wm.usd_export` (custom properties on), runs the project's
Python on it (`python -m usdlightvol.dcc.blender_bridge`, the preference "usdlightvol Python";
Blender's own Python lacks the baker's dependencies), shows its progress in the status bar
(Esc cancels: the baker then writes nothing), and brings each baked VDB back as a Volume object
(grids L0, L1r, L1g, L1b, validity; world-placed by the VDB's own transform) with a point cloud
of its probes, in the collection "Light Volumes (baked)".  Run headless (`bpy.app.background`)
the operator bakes in one go.

Nothing here imports usdlightvol: only bpy and the standard library.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import signal
import subprocess
import tempfile
import threading
from pathlib import Path

import bpy

MARK = "light_volume"
RESOLUTION = "light_volume_resolution"
COLLECTION = "Light Volumes (baked)"


def _python() -> str:
    """The Python that runs the baker: the add-on preference, else $USDLIGHTVOL_PYTHON, else python3."""
    try:
        prefs = bpy.context.preferences.addons[__package__].preferences
        if prefs.python:
            return bpy.path.abspath(prefs.python)
    except (KeyError, AttributeError):
        pass
    return os.environ.get("USDLIGHTVOL_PYTHON", "python3")


def marked_objects(scene) -> list:
    """The scene's Empties marked as light volumes."""
    return [o for o in scene.objects if o.type == "EMPTY" and o.get(MARK)]


def mark(obj, resolution=None) -> None:
    """Make an Empty a light volume (cube of display size 0.5: the baker's unit cube)."""
    obj.empty_display_type = "CUBE"
    obj.empty_display_size = 0.5
    obj[MARK] = True
    if resolution is not None:
        obj[RESOLUTION] = [int(r) for r in resolution]


def export_scene(folder: Path) -> Path:
    """The scene as USD (custom properties exported as userProperties:*)."""
    path = folder / "scene.usdc"
    bpy.ops.wm.usd_export(filepath=str(path), export_custom_properties=True, selected_objects_only=False)
    return path


def bridge_command(exported: Path, out: Path, samples: int, seed: int) -> list[str]:
    cmd = [_python(), "-m", "usdlightvol.dcc.blender_bridge", str(exported), "--out", str(out), "--seed", str(seed)]
    if samples > 0:
        cmd += ["--samples", str(samples)]
    return cmd


def import_results(result: dict) -> list:
    """Volume objects (and probe point clouds) for the baked volumes, replacing earlier ones."""
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
        bpy.context.scene.collection.children.link(coll)
    for obj in list(coll.objects):
        data = obj.data
        bpy.data.objects.remove(obj, do_unlink=True)
        if data is not None and data.users == 0:
            (bpy.data.volumes if isinstance(data, bpy.types.Volume) else bpy.data.meshes).remove(data)
    made = []
    for v in result["volumes"]:
        vol = bpy.data.volumes.new(f"{v['object']} light")
        vol.filepath = v["vdb"]
        obj = bpy.data.objects.new(f"{v['object']} light", vol)
        obj["usdlightvol_prim"] = v["path"]
        obj["usdlightvol_error_L0"] = float(v["error_L0"])
        obj["usdlightvol_mean_L0"] = float(v["mean_L0"])
        obj.data.display.density = 0.1
        coll.objects.link(obj)
        mesh = bpy.data.meshes.new(f"{v['object']} probes")
        mesh.from_pydata([tuple(p) for p in v["probes"]], [], [])
        probes = bpy.data.objects.new(f"{v['object']} probes", mesh)
        coll.objects.link(probes)
        made += [obj, probes]
    return made


class _Run:
    """The bridge process and a thread reading its JSON lines into a queue."""

    def __init__(self, cmd: list[str]):
        self.cmd = cmd
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue = queue.Queue()
        self.stderr: collections.deque = collections.deque(maxlen=20)  # its last log lines
        self.result: dict | None = None
        self.error: str | None = None
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        # stderr read as it comes too: a baker with many warnings would otherwise fill the pipe and wait
        self.log_thread = threading.Thread(target=self._read_log, daemon=True)
        self.log_thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            try:
                self.lines.put(json.loads(line))
            except json.JSONDecodeError:
                pass

    def _read_log(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            if line.strip():
                self.stderr.append(line.rstrip())

    def poll(self) -> tuple[float | None, str]:
        """(latest progress fraction or None, its status); keeps result / error when they come."""
        fraction, status = None, ""
        while True:
            try:
                rec = self.lines.get_nowait()
            except queue.Empty:
                return fraction, status
            if "progress" in rec:
                fraction, status = rec["progress"], rec.get("status", "")
            elif "result" in rec:
                self.result = rec["result"]
            elif "error" in rec:
                self.error = rec["error"]

    def finish(self) -> None:
        self.proc.wait()
        self.thread.join()
        self.log_thread.join()
        self.poll()
        if self.result is None and self.error is None:
            last = self.stderr[-1] if self.stderr else ""
            self.error = f"the baker ({self.cmd[0]}) ended with code {self.proc.returncode}" + (
                f": {last}" if last else ""
            )

    def cancel(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # the baker stops within a chunk and writes nothing


class USDLIGHTVOL_OT_add(bpy.types.Operator):
    """Add an Empty marked as a light volume (its cube is the volume)"""

    bl_idname = "usdlightvol.add_volume"
    bl_label = "Add Light Volume"
    bl_options = {"REGISTER", "UNDO"}

    resolution: bpy.props.IntVectorProperty(name="Resolution", size=3, default=(8, 8, 8), min=1)  # type: ignore[valid-type]

    def execute(self, context):
        obj = bpy.data.objects.new("LightVolume", None)
        context.collection.objects.link(obj)
        obj.location = context.scene.cursor.location
        mark(obj, self.resolution)
        return {"FINISHED"}


class USDLIGHTVOL_OT_bake(bpy.types.Operator):
    """Export the scene to USD, bake its light volumes with usdlightvol and import the result"""

    bl_idname = "usdlightvol.bake"
    bl_label = "Bake Light Volumes"

    samples: bpy.props.IntProperty(name="Samples", default=0, min=0, description="per voxel; 0: adaptive to 1%")  # type: ignore[valid-type]
    seed: bpy.props.IntProperty(name="Seed", default=0)  # type: ignore[valid-type]
    folder: bpy.props.StringProperty(  # type: ignore[valid-type]
        name="Folder", default="", subtype="DIR_PATH", description="empty: a new temporary folder"
    )

    _run: _Run | None = None
    _timer = None

    def _start(self, context) -> bool:
        if not marked_objects(context.scene):
            self.report({"ERROR"}, "no light volume in the scene: add one (Add Light Volume) or mark an Empty")
            return False
        folder = Path(bpy.path.abspath(self.folder)) if self.folder else Path(tempfile.mkdtemp(prefix="usdlightvol-"))
        folder.mkdir(parents=True, exist_ok=True)
        exported = export_scene(folder)
        try:
            self._run = _Run(bridge_command(exported, folder / "baked", self.samples, self.seed))
        except OSError as e:
            self.report(
                {"ERROR"}, f"cannot run the baker {_python()}: {e.strerror} (set the add-on's usdlightvol Python)"
            )
            return False
        return True

    def _done(self, context) -> set[str]:
        run = self._run
        assert run is not None
        run.finish()
        if run.error is not None:
            self.report({"ERROR"} if "cancel" not in run.error else {"WARNING"}, run.error)
            return {"CANCELLED"}
        assert run.result is not None
        made = import_results(run.result)
        context.scene["usdlightvol_layer"] = run.result["layer"]
        self.report({"INFO"}, f"baked {len(made) // 2} light volume(s) into {run.result['layer']}")
        return {"FINISHED"}

    def execute(self, context):  # headless, or from a script: in one go
        if not self._start(context):
            return {"CANCELLED"}
        assert self._run is not None
        while self._run.proc.poll() is None:
            fraction, status = self._run.poll()
            if fraction is not None:
                print(f"usdlightvol: {100 * fraction:5.1f}% {status}", flush=True)
            self._run.thread.join(0.1)
        return self._done(context)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.progress_begin(0.0, 1.0)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        run = self._run
        assert run is not None
        if event.type in {"ESC", "RIGHTMOUSE"}:
            run.cancel()
        if event.type != "TIMER" and event.type not in {"ESC", "RIGHTMOUSE"}:
            return {"PASS_THROUGH"}
        fraction, status = run.poll()
        wm = context.window_manager
        if fraction is not None:
            wm.progress_update(fraction)
            context.workspace.status_text_set(f"usdlightvol: {100 * fraction:.0f}% {status} (Esc: cancel)")
        if run.proc.poll() is None:
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        return self._done(context)


class USDLIGHTVOL_PT_panel(bpy.types.Panel):
    bl_label = "Light Volumes"
    bl_idname = "USDLIGHTVOL_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "usdlightvol"

    def draw(self, context):
        layout = self.layout
        layout.operator(USDLIGHTVOL_OT_add.bl_idname, icon="CUBE")
        obj = context.active_object
        if obj is not None and obj.type == "EMPTY" and MARK in obj:
            box = layout.box()
            box.label(text=obj.name)
            box.prop(obj, f'["{MARK}"]', text="Light volume")
            if RESOLUTION in obj:
                box.prop(obj, f'["{RESOLUTION}"]', text="Resolution")
        layout.label(text=f"{len(marked_objects(context.scene))} light volume(s) in the scene")
        layout.operator(USDLIGHTVOL_OT_bake.bl_idname, icon="LIGHT")


class USDLIGHTVOL_Preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python: bpy.props.StringProperty(  # type: ignore[valid-type]
        name="usdlightvol Python",
        subtype="FILE_PATH",
        description="the Python of a usdlightvol set-up (its .venv/bin/python); empty: $USDLIGHTVOL_PYTHON or python3",
    )

    def draw(self, context):
        self.layout.prop(self, "python")


CLASSES = (USDLIGHTVOL_Preferences, USDLIGHTVOL_OT_add, USDLIGHTVOL_OT_bake, USDLIGHTVOL_PT_panel)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)


def unregister() -> None:
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
