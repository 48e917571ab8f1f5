"""Tracing the volumes of a bake on an engine, with progress, cancel and Ctrl-C.

The engine (engines.py) runs in a worker thread; this thread reports progress about ten times
a second and watches for a stop (the cancel event, a progress callback that raised, SIGINT or
SIGTERM), after which the tracing threads stop within one chunk and are joined."""

from __future__ import annotations

import os
import threading
import time as _time
from collections.abc import Callable

import numpy as np

from usdlightvol.errors import BakeCancelled
from usdlightvol.options import BakeOptions
from usdlightvol.pipeline import engines, workunits
from usdlightvol.pipeline.assembly import Assembly
from usdlightvol.pipeline.results import warn
from usdlightvol.pipeline.workunits import Stopping, VolumeResults
from usdlightvol.usd.volumes import LightVolume


class Stopped(BaseException):
    """Raised inside the tracing threads to stop them (cancel, Ctrl-C, SIGTERM)."""


def trace_volumes(
    st,
    in_path: str,
    live: bool,
    asm: Assembly,
    opts: BakeOptions,
    todo: list[LightVolume],
    report: Callable[[float, str], None],
    cancel: threading.Event | None,
    adaptive_args: Stopping,
) -> tuple[dict[str, VolumeResults], float]:
    """Trace the volumes to bake as work units (workunits.py) on the chosen engine
    (engines.py): (path -> VolumeResults, wall seconds of the tracing, engine start-up such
    as a LocalCluster's not counted)."""
    if not todo:
        return {}, 0.0
    total = max(1, sum(v.voxel_count for v in todo))
    done = [0]
    scene, recipe = asm.scene, asm.recipe
    samples = recipe.samples_used
    if opts.scheduler is None:
        engine = engines.local_engine(asm, opts.threads or os.cpu_count() or 1, todo)
        where = ""
    else:
        key, payload = engines.stage_source(st, in_path, live, opts.strict)
        engine = engines.DaskEngine(opts.scheduler, key, payload, recipe, engines.scene_check_digest(scene))
        where = " on the cluster"
    units = workunits.plan_units(
        todo, samples, recipe.adaptive, engine.unit_paths(sum(v.voxel_count for v in todo) * samples)
    )
    ends = np.cumsum([v.voxel_count for v in todo])

    def status() -> str:  # the volume the voxels done so far have reached (stage order)
        i = min(int(np.searchsorted(ends, done[0], side="right")), len(todo) - 1)
        return f"tracing {todo[i].path} ({i + 1} of {len(todo)}){where}"

    t0 = _time.perf_counter()
    try:
        traced = _run(
            lambda tick: engine.trace(units, {v.path: v for v in todo}, tick, **adaptive_args),
            lambda: report(min(done[0] / total, 0.999), status()),
            done,
            cancel,
        )
        if engine.restarts:
            warn(
                scene.warnings,
                f"{engine.restarts} worker(s) lost during the bake; their work units ran again "
                "elsewhere (results do not depend on where a unit runs)",
            )
        return traced, _time.perf_counter() - t0
    finally:
        engine.close()


def _run(
    run: Callable[[Callable[[int], None]], object],
    report: Callable[[], None],
    done: list[int],
    cancel: threading.Event | None,
):
    """run(tick) in a worker thread while this thread reports progress and watches `cancel`.

    tick(n) (from the tracing threads, before and after each chunk) counts voxel passes and
    raises Stopped once a stop is asked for: cancel set, a progress callback that raised, or
    KeyboardInterrupt / SystemExit here (Ctrl-C, SIGTERM).  The worker is always joined before
    this returns or raises, so nothing keeps writing afterwards."""
    stop = threading.Event()
    lock = threading.Lock()
    box: dict = {}

    def tick(n: int) -> None:
        if stop.is_set() or (cancel is not None and cancel.is_set()):
            raise Stopped()
        with lock:
            done[0] += n

    def work() -> None:
        try:
            box["result"] = run(tick)
        except BaseException as e:  # handed to the calling thread
            box["error"] = e

    report()  # at least once before and once after, however fast the work
    worker = threading.Thread(target=work, name="usdlightvol-bake", daemon=True)
    worker.start()
    try:
        while worker.is_alive():
            worker.join(0.1)
            report()
    except BaseException:
        stop.set()
        while worker.is_alive():
            worker.join(0.1)
        raise
    error = box.get("error")
    if isinstance(error, Stopped):
        report()  # raises BakeCancelled when cancel is set
        raise BakeCancelled("bake stopped; nothing was written and the stage is as it was")
    if error is not None:
        raise error
    return box["result"]
