"""Running a bake's work units: in this process, or on a Dask distributed cluster.

    LocalEngine(integ, scene, threads)          units in order, each unit's blocks on threads
    DaskEngine("tcp://host:8786", source, ...)  units sent to a running dask.distributed
    DaskEngine("local:N", ...)                  a LocalCluster of N worker processes (1 thread each)

Both return, per volume, a workunits.VolumeAssembly filled as units finish (results only:
the client never holds more than the result arrays plus the units in flight).  A Dask worker
loads the scene once per (stage source, scene settings) and keeps it (a per-process cache):
the source is the stage's file path when the bake reads a saved file (shared storage: the
worker checks the file's modification time), or the flattened stage as text, shipped once per
worker (client.scatter(broadcast=True)) for a live or unsaved stage.  Every unit result carries
the worker's scene hash (rebake.geometry_digest + lights); a worker whose scene differs from the
client's is a BakeError.  Units on one worker run one at a time, their blocks on the worker's
threads, so ray counts per unit are exact.  Dask is optional: pip install usdlightvol[farm].
"""
from __future__ import annotations

import hashlib
import os
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from usdlightvol.errors import BakeError
from usdlightvol.pipeline.workunits import UNIT_PATHS, UnitResult, VolumeAssembly, WorkUnit, run_unit

_CACHE_SIZE = 2                          # scenes kept per worker process
UNITS_PER_THREAD = 4                     # a Dask bake is cut into at least this many units per worker thread


@dataclass(frozen=True)
class SceneSettings:
    """What a worker needs besides the stage to rebuild the client's integrator."""
    samples: int
    seed: int
    max_depth: int | None
    qmc: bool
    time: float | None
    strict: bool
    subdiv_level: int | None
    cache: bool = False        # build the radiance cache (cache.for_scene) on the worker
    cache_target: float | None = None   # the bake's target error (its cache's gathers: cache.gather_scale)


def scene_check_digest(scene) -> str:
    """The digest a worker's scene must share with the client's: geometry and lights as read."""
    from usdlightvol.pipeline import rebake
    vpaths = [v.path for v in scene.volumes]
    paths = list(scene.link_paths or scene.prim_paths)
    return rebake.digest(rebake.geometry_digest(scene), [rebake.light_digest(l, vpaths, paths) for l in scene.lights],
                         [(v.path, np.asarray(v.world), tuple(v.resolution)) for v in scene.volumes])


class LocalEngine:
    """Work units in this process: one unit after another, each unit's blocks on `threads`."""

    def __init__(self, integ, scene, threads: int):
        self.integ, self.scene, self.threads = integ, scene, max(1, int(threads))

    def trace(self, units: list[WorkUnit], volumes: dict, tick: Callable[[int], None], **adaptive
              ) -> dict[str, VolumeAssembly]:
        out = {p: VolumeAssembly(v) for p, v in volumes.items()}
        for u in units:
            out[u.volume].add(run_unit(self.integ, volumes[u.volume], self.scene.origin, u, self.threads, tick,
                                       **adaptive))
        return out

    def unit_paths(self, total_paths: int) -> int:
        """Paths per work unit: units here only bound memory (each one's blocks run on threads)."""
        return UNIT_PATHS

    def close(self) -> None:
        pass


# -- worker side ----------------------------------------------------------------------------------
_worker_cache: dict = {}
_worker_lock = threading.Lock()


class _WorkerScene:
    def __init__(self, scene, integ, digest):
        self.scene, self.integ, self.digest = scene, integ, digest
        self.volumes = {v.path: v for v in scene.volumes}
        self.lock = threading.Lock()


def _open_source(source: tuple):
    from pxr import Sdf, Usd
    from usdlightvol.usd.stage import open_stage
    kind = source[0]
    if kind == "file":
        _, path, mtime_ns, strict = source
        try:
            now = os.stat(path).st_mtime_ns
        except OSError:
            raise BakeError(f"{path}: the stage is not readable on this worker; a farm bake needs the stage on "
                            "storage every worker sees at the same path") from None
        if now != mtime_ns:
            raise BakeError(f"{path}: the stage on this worker differs from the client's (modification time)")
        return open_stage(path, strict=strict)
    _, _, text = source
    layer = Sdf.Layer.CreateAnonymous(".usda")
    if not layer.ImportFromString(text):
        raise BakeError("the shipped stage could not be read on a worker")
    return Usd.Stage.Open(layer)


def worker_scene(source_key: tuple, source: tuple, settings: SceneSettings) -> _WorkerScene:
    """The scene of this worker process for (source, settings), loaded once and cached."""
    key = (source_key, settings)
    with _worker_lock:
        hit = _worker_cache.get(key)
        if hit is not None:
            return hit
        from pxr import Usd
        from usdlightvol.usd import schema
        from usdlightvol.transport.integrator import ProbeIntegrator
        from usdlightvol.scene.scene import read_scene
        from usdlightvol.transport.trace import Tracer
        schema.register()
        st = _open_source(source)
        tc = Usd.TimeCode.Default() if settings.time is None else Usd.TimeCode(settings.time)
        scene = read_scene(st, tc, strict=settings.strict, subdiv_level=settings.subdiv_level)
        tracer = Tracer(scene.vertices, scene.triangles)
        integ = ProbeIntegrator(scene, tracer, settings.samples, settings.seed, 1, settings.max_depth, settings.qmc)
        if settings.cache:
            from usdlightvol.transport.radiance_cache import for_scene
            integ.cache = for_scene(integ, scene, settings.seed, 1, settings.cache_target)
        ws = _WorkerScene(scene, integ, scene_check_digest(scene))
        while len(_worker_cache) >= _CACHE_SIZE:
            _worker_cache.pop(next(iter(_worker_cache)))
        _worker_cache[key] = ws
        return ws


def _worker_threads() -> int:
    try:
        from distributed import get_worker
        w = get_worker()
        return int(getattr(w.state, "nthreads", None) or getattr(w, "nthreads", 1))
    except Exception:
        return 1


def run_on_worker(source_key: tuple, source, settings: SceneSettings, unit: WorkUnit, adaptive: dict) -> UnitResult:
    """A Dask task: one unit on this worker's cached scene (source may be the shipped text)."""
    if isinstance(source, str):                   # the scattered text arrives resolved
        source = ("text", source_key[1], source)
    ws = worker_scene(source_key, source, settings)
    remaining = adaptive.pop("remaining", None)
    if remaining is not None:
        adaptive["deadline"] = time.perf_counter() + remaining
    vol = ws.volumes.get(unit.volume)
    if vol is None:
        raise BakeError(f"{unit.volume}: the worker's stage has no such light volume")
    with ws.lock:
        res = run_unit(ws.integ, vol, ws.scene.origin, unit, _worker_threads(), None, **adaptive)
    res.scene_hash = ws.digest
    return res


# -- client side ----------------------------------------------------------------------------------
def stage_source(st, in_path: str | None, live: bool, strict: bool) -> tuple[tuple, object]:
    """(key, payload) telling workers how to load the stage: a file path on shared storage, or
    the flattened stage text (live or unsaved stages)."""
    if not live and in_path:
        path = os.path.abspath(in_path)
        return ("file", path, os.stat(path).st_mtime_ns, strict), None
    text = st.Flatten().ExportToString()
    sha = hashlib.sha256(text.encode()).hexdigest()
    return ("text", sha), text


def _connect(address: str):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise BakeError("scheduler= needs Dask distributed: pip install 'usdlightvol[farm]'") from None
    if address.startswith("local:"):
        try:
            n = int(address.split(":", 1)[1])
            if n < 1:
                raise ValueError
        except ValueError:
            raise BakeError(f"scheduler {address!r}: local:N needs a worker count N >= 1") from None
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    try:
        return Client(address, timeout="20s"), None
    except (OSError, TimeoutError) as e:
        raise BakeError(f"scheduler {address}: cannot connect ({e})") from None


class DaskEngine:
    """Work units on a Dask cluster (an address, "local:N", or a distributed.Client)."""

    def __init__(self, scheduler, source_key: tuple, payload, settings: SceneSettings, client_digest: str):
        self.cluster = None
        if isinstance(scheduler, str):
            self.client, self.cluster = _connect(scheduler)
            self.own = True
        else:
            self.client, self.own = scheduler, False
        self.source_key, self.settings, self.digest = source_key, settings, client_digest
        self.source = source_key if payload is None else self.client.scatter(payload, broadcast=True)

    def unit_paths(self, total_paths: int) -> int:
        """Paths per work unit: at most UNIT_PATHS, and small enough for UNITS_PER_THREAD units per
        worker thread, so a small bake still spreads over the cluster (results do not depend on it)."""
        threads = sum(self.client.nthreads().values()) or 1
        return max(1, min(UNIT_PATHS, total_paths // (UNITS_PER_THREAD * threads)))

    def trace(self, units: list[WorkUnit], volumes: dict, tick: Callable[[int], None], **adaptive
              ) -> dict[str, VolumeAssembly]:
        from distributed import as_completed
        out = {p: VolumeAssembly(v) for p, v in volumes.items()}
        deadline = adaptive.pop("deadline", None)
        threads = sum(self.client.nthreads().values()) or 1
        inflight = max(2, 2 * threads)
        todo = list(units)
        futures = []

        def submit(u: WorkUnit):
            extra = dict(adaptive)
            if deadline is not None:
                extra["remaining"] = deadline - time.perf_counter()
            f = self.client.submit(run_on_worker, self.source_key, self.source, self.settings, u, extra,
                                   pure=False, key=f"usdlightvol-{u.volume}-{u.start}-{os.urandom(4).hex()}")
            futures.append(f)
            return f

        pending = as_completed([submit(todo.pop(0)) for _ in range(min(inflight, len(todo)))])
        try:
            for f in pending:
                tick(0)
                res: UnitResult = f.result()
                f.release()
                if res.scene_hash != self.digest:
                    raise BakeError(f"{res.volume}: a worker read a different scene from the client's (is the stage "
                                    "and everything it references on shared storage, unchanged?)")
                out[res.volume].add(res)
                tick(res.stop - res.start)
                if todo:
                    pending.add(submit(todo.pop(0)))
        except BaseException:
            self.client.cancel(futures)
            raise
        return out

    def close(self) -> None:
        if self.own:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()
