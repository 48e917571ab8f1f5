"""Engines: where a bake's work units run.  One protocol (`Engine`): work units in, per-volume
results out.

    LocalEngine(integ, origin, threads, pool)   this process: units in order, each unit's blocks
                                                on threads (an adaptive volume's rounds on a RoundPool)
    ProcessEngine(integ, origin, workers)       processes forked from this one (copy-on-write scene)
    DaskEngine("tcp://host:8786", ...)          a running dask.distributed cluster
    DaskEngine("local:N", ...)                  a LocalCluster of N worker processes (1 thread each)
    local_engine(assembly, workers, volumes)    the local engine a bake of these volumes uses

Every engine returns, per volume, a workunits.VolumeResults filled as units finish (results
only: the client never holds more than the result arrays plus the units in flight).  Local
engines trace with the bake's own Assembly (pipeline/assembly.py); a Dask worker builds one from
the bake's Recipe, once per (stage source, recipe), and keeps it (a per-process cache).  The
source is the stage's file path when the bake reads a saved file (shared storage: the worker
checks the file's modification time), or the flattened stage as text, shipped once per worker
(client.scatter(broadcast=True)) for a live or unsaved stage.  Every unit result carries the
worker's scene hash (rebake.geometry_digest + lights); a worker whose scene differs from the
client's is a BakeError.  Units on one worker run one at a time, their blocks on the worker's
threads, so ray counts per unit are exact.  Dask is optional: pip install usdlightvol[farm].
"""

from __future__ import annotations

import hashlib
import logging
import multiprocessing
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, Literal, Protocol, Unpack

import numpy as np
from numpy.typing import NDArray

from usdlightvol.errors import BakeError
from usdlightvol.pipeline.assembly import Assembly, Recipe
from usdlightvol.pipeline.caches import Tally
from usdlightvol.pipeline.workunits import UNIT_PATHS, Stopping, UnitResult, VolumeResults, WorkUnit, run_unit
from usdlightvol.scene.scene import Scene
from usdlightvol.transport import integrator as integrate
from usdlightvol.transport.integrator import ProbeIntegrator
from usdlightvol.usd.volumes import LightVolume

if TYPE_CHECKING:
    from distributed import Client, LocalCluster
    from pxr import Usd

Tick = Callable[[int], None]
# How a worker finds the stage: a file on shared storage (path, modification time in ns, strict)
# or, for a live or unsaved stage, the flattened text's sha256 (the text is shipped beside it).
FileSource = tuple[Literal["file"], str, int, bool]
SourceKey = FileSource | tuple[Literal["text"], str]
Source = FileSource | tuple[Literal["text"], str, str]  # the text source carries the text itself
Vectors = NDArray[np.float64]  # (n, 3) points or directions


class Engine(Protocol):
    """Runs work units: `trace` fills one VolumeResults per volume from the units' results,
    calling tick(n) as voxel passes finish (tick may raise to stop: the engine then stops its
    work); `restarts` counts units run again after a worker was lost."""

    restarts: int

    def unit_paths(self, total_paths: int) -> int:
        """Paths per work unit for a bake of total_paths paths (results never depend on it)."""
        ...

    def trace(
        self, units: list[WorkUnit], volumes: dict[str, LightVolume], tick: Tick, **adaptive: Unpack[Stopping]
    ) -> dict[str, VolumeResults]:
        """Run the units; per volume path, its results."""
        ...

    def close(self) -> None:
        """Release processes, pools or cluster connections."""
        ...


_CACHE_SIZE = 2  # scenes kept per worker process
UNITS_PER_THREAD = 4  # a Dask bake is cut into at least this many units per worker thread


def scene_check_digest(scene: Scene) -> str:
    """The digest a worker's scene must share with the client's: geometry and lights as read."""
    from usdlightvol.pipeline import rebake

    vpaths = [v.path for v in scene.volumes]
    paths = list(scene.link_paths or scene.prim_paths)
    return rebake.digest(
        rebake.geometry_digest(scene),
        [(rebake.light_digest(l, scene.origin), rebake.link_membership(l, vpaths + paths)) for l in scene.lights],
        # the volumes as read (a laid-out volume's own grid; its generated children are shipped)
        [(v.path, np.asarray(v.world), tuple(v.pilot or v.resolution)) for v in scene.volumes if v.parent is None],
    )


class LocalEngine:
    """Work units in this process: one unit after another, each unit's blocks on `threads`;
    with a RoundPool, an adaptive volume's rounds run their chunks on its processes."""

    def __init__(self, integ: ProbeIntegrator, origin: Vectors, threads: int, pool: RoundPool | None = None):
        self.integ, self.origin, self.threads, self.pool = integ, origin, max(1, int(threads)), pool
        self.restarts = 0

    def trace(
        self, units: list[WorkUnit], volumes: dict[str, LightVolume], tick: Tick, **adaptive: Unpack[Stopping]
    ) -> dict[str, VolumeResults]:
        out = {p: VolumeResults(v) for p, v in volumes.items()}
        for u in units:
            out[u.volume].add(
                run_unit(self.integ, volumes[u.volume], self.origin, u, self.threads, tick, pool=self.pool, **adaptive)
            )
        return out

    def unit_paths(self, total_paths: int) -> int:
        """Paths per work unit: units here only bound memory (each one's blocks run on threads)."""
        return UNIT_PATHS

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()


def local_engine(asm: Assembly, workers: int, volumes: list[LightVolume]) -> Engine:
    """The engine of a bake in this process: forked processes for enough work over several
    volumes (or units), threads otherwise (an adaptive single volume's rounds on a RoundPool)."""
    samples, adaptive = asm.recipe.samples_used, asm.recipe.adaptive
    integ, origin = asm.integrator, asm.scene.origin
    if use_processes(workers, volumes, samples, adaptive):  # both cores, no shared interpreter lock
        return ProcessEngine(integ, origin, workers)
    pool = RoundPool(integ, workers) if use_round_pool(workers, volumes, samples, adaptive) else None
    return LocalEngine(integ, origin, workers, pool)


# -- worker side ----------------------------------------------------------------------------------
_worker_cache: dict[tuple[SourceKey, Recipe], _WorkerScene] = {}
_worker_lock = threading.Lock()


class _WorkerScene:
    def __init__(self, scene: Scene, integ: ProbeIntegrator, digest: str):
        self.scene, self.integ, self.digest = scene, integ, digest
        self.volumes = {v.path: v for v in scene.volumes}
        self.lock = threading.Lock()


def _open_source(source: Source) -> Usd.Stage:
    from pxr import Sdf, Usd

    from usdlightvol.usd.stage import open_stage

    if source[0] == "file":
        _, path, mtime_ns, strict = source
        try:
            now = os.stat(path).st_mtime_ns
        except OSError:
            raise BakeError(
                f"{path}: the stage is not readable on this worker; a farm bake needs the stage on "
                "storage every worker sees at the same path"
            ) from None
        if now != mtime_ns:
            raise BakeError(f"{path}: the stage on this worker differs from the client's (modification time)")
        return open_stage(path, strict=strict)
    _, _, text = source
    layer = Sdf.Layer.CreateAnonymous(".usda")
    if not layer.ImportFromString(text):
        raise BakeError("the shipped stage could not be read on a worker")
    return Usd.Stage.Open(layer)


def worker_scene(source_key: SourceKey, source: Source, recipe: Recipe) -> _WorkerScene:
    """The scene and integrator of this worker process for (source, recipe), built once by the
    one assembly (as the client's) and cached."""
    key = (source_key, recipe)
    with _worker_lock:
        hit = _worker_cache.get(key)
        if hit is not None:
            return hit
        from pxr import Usd

        from usdlightvol.scene.scene import read_scene
        from usdlightvol.usd import schema

        schema.register()
        st = _open_source(source)
        tc = Usd.TimeCode.Default() if recipe.time is None else Usd.TimeCode(recipe.time)
        scene = read_scene(st, tc, strict=recipe.strict, subdiv_level=recipe.subdiv_level)
        ws = _WorkerScene(scene, Assembly(scene, recipe, 1).integrator, scene_check_digest(scene))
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


def run_on_worker(
    source_key: SourceKey,
    source: FileSource | str,
    recipe: Recipe,
    unit: WorkUnit,
    adaptive: Stopping,
    remaining: float | None,
    planned: LightVolume | None = None,
) -> UnitResult:
    """A Dask task: one unit on this worker's cached scene (source may be the shipped text);
    `remaining` is the time budget's seconds left when it was submitted (clocks differ between
    machines: the worker's deadline is its own clock plus that)."""
    # the scattered text arrives resolved
    src: Source = ("text", source_key[1], source) if isinstance(source, str) else source
    ws = worker_scene(source_key, src, recipe)
    if remaining is not None:
        adaptive["deadline"] = time.perf_counter() + remaining
    # a volume laid out by the lighting (its coarse grid, or a generated child) comes with the
    # unit: the worker's stage has it at its grid as read (the pilot's), or not at all
    vol = ws.volumes.get(unit.volume if planned is None else planned.source)
    if vol is None:
        raise BakeError(f"{unit.volume}: the worker's stage has no such light volume")
    if planned is not None:
        vol = planned
    with ws.lock:
        res = run_unit(ws.integ, vol, ws.scene.origin, unit, _worker_threads(), None, **adaptive)
    res.scene_hash = ws.digest
    return res


# -- client side ----------------------------------------------------------------------------------
def stage_source(st: Usd.Stage, in_path: str | None, live: bool, strict: bool) -> tuple[SourceKey, str | None]:
    """(key, payload) telling workers how to load the stage: a file path on shared storage, or
    the flattened stage text (live or unsaved stages)."""
    if not live and in_path:
        path = os.path.abspath(in_path)
        return ("file", path, os.stat(path).st_mtime_ns, strict), None
    text = st.Flatten().ExportToString()
    sha = hashlib.sha256(text.encode()).hexdigest()
    return ("text", sha), text


def _connect(address: str) -> tuple[Client, LocalCluster | None]:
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
        # its workers' own log lines stay quiet (errors only): a lost worker is reported by the bake
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.ERROR
        )
        return Client(cluster), cluster
    try:
        return Client(address, timeout="20s"), None
    except (OSError, TimeoutError) as e:
        raise BakeError(f"scheduler {address}: cannot connect ({e})") from None
    except (ValueError, TypeError) as e:  # Dask's parser: an unknown scheme, a malformed address
        raise BakeError(
            f"scheduler {address!r}: not a scheduler address ({e}); give tcp://HOST:PORT or local:N"
        ) from None


class DaskEngine:
    """Work units on a Dask cluster (an address, "local:N", or a distributed.Client)."""

    def __init__(
        self, scheduler: str | Client, source_key: SourceKey, payload: str | None, recipe: Recipe, client_digest: str
    ):
        self.cluster: LocalCluster | None = None
        self.restarts = 0
        if isinstance(scheduler, str):
            self.client, self.cluster = _connect(scheduler)
            self.own = True
        else:
            self.client, self.own = scheduler, False
        self.source_key, self.recipe, self.digest = source_key, recipe, client_digest
        self.source = source_key if payload is None else self.client.scatter(payload, broadcast=True)

    def unit_paths(self, total_paths: int) -> int:
        """Paths per work unit: at most UNIT_PATHS, and small enough for UNITS_PER_THREAD units per
        worker thread, so a small bake still spreads over the cluster (results do not depend on it)."""
        threads = sum(self.client.nthreads().values()) or 1
        return max(1, min(UNIT_PATHS, total_paths // (UNITS_PER_THREAD * threads)))

    def _workers(self) -> set[str]:
        return set(self.client.scheduler_info().get("workers", {}))

    def trace(
        self, units: list[WorkUnit], volumes: dict[str, LightVolume], tick: Tick, **adaptive: Unpack[Stopping]
    ) -> dict[str, VolumeResults]:
        from distributed import as_completed

        out = {p: VolumeResults(v) for p, v in volumes.items()}
        seen = self._workers()
        lost: set[str] = set()
        deadline = adaptive.pop("deadline", None)
        threads = sum(self.client.nthreads().values()) or 1
        inflight = max(2, 2 * threads)
        todo = list(units)
        futures = []

        def submit(u: WorkUnit) -> Any:  # a distributed.Future
            remaining = None if deadline is None else deadline - time.perf_counter()
            f = self.client.submit(
                run_on_worker,
                self.source_key,
                self.source,
                self.recipe,
                u,
                adaptive.copy(),
                remaining,
                volumes[u.volume] if volumes[u.volume].parent or volumes[u.volume].pilot else None,
                pure=False,
                key=f"usdlightvol-{u.volume}-{u.start}-{os.urandom(4).hex()}",
            )
            futures.append(f)
            return f

        pending = as_completed([submit(todo.pop(0)) for _ in range(min(inflight, len(todo)))])
        try:
            for f in pending:
                tick(0)
                res: UnitResult = f.result()
                f.release()
                if res.scene_hash != self.digest:
                    raise BakeError(
                        f"{res.volume}: a worker read a different scene from the client's (is the stage "
                        "and everything it references on shared storage, unchanged?)"
                    )
                out[res.volume].add(res)
                now = self._workers()  # a worker lost mid-bake: Dask runs its units again
                lost |= seen - now
                seen |= now
                self.restarts = len(lost)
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


# -- worker processes ------------------------------------------------------------------------
# Python threads share one interpreter lock: between Embree calls (which release it) the
# integrator's numpy code holds it, so threads alone do not fill two cores.  ProcessEngine runs
# work units in processes forked after the scene, the Embree BVH and the integrator exist (the
# children share them copy-on-write); each unit's results are the same whichever process runs
# it (see the module notes), so the bake is bit-identical to one in a single thread.
UNITS_PER_WORKER = 4  # units per process at least, so that the last ones balance
MIN_PROCESS_PATHS = 1 << 18  # below this many paths a bake stays in this process (forking costs more)
# (integrator, volumes, origin, stopping rule) seen by the children
_FORKED: tuple[ProbeIntegrator, dict[str, LightVolume], Vectors, Stopping] | None = None


def can_fork() -> bool:
    """True where worker processes are forked: Linux (macOS's system libraries are not safe to
    use after fork(), Windows has none)."""
    return sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods()


def use_round_pool(workers: int, volumes: list[LightVolume], samples: int, adaptive: bool) -> bool:
    """Whether an adaptive local bake of one volume runs its rounds' chunks on a RoundPool."""
    paths = sum(v.voxel_count for v in volumes) * max(1, int(samples))
    return workers > 1 and can_fork() and paths >= MIN_PROCESS_PATHS and adaptive and len(volumes) == 1


def use_processes(workers: int, volumes: list[LightVolume], samples: int, adaptive: bool) -> bool:
    """Whether a local bake runs on ProcessEngine: several workers, room to fork, enough work,
    and for adaptive bakes (one unit per volume) more than one volume."""
    paths = sum(v.voxel_count for v in volumes) * max(1, int(samples))
    return workers > 1 and can_fork() and paths >= MIN_PROCESS_PATHS and (not adaptive or len(volumes) > 1)


def _prepare(integ: ProbeIntegrator) -> None:
    """Make, once and before the fork, what the integrator would otherwise make lazily in every
    child: the Embree BVH (committed on the first query) and the closed-prim test."""
    if not integ.tracer.empty:
        integ.tracer.closest(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
        _ = integ.closed


def _quiet_child() -> None:
    """Signals in a worker: Ctrl-C is the parent's to handle, and SIGTERM (how the parent ends
    its workers) ends it at once, not through a handler inherited from the parent (the CLI's)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _child_start() -> None:
    _quiet_child()


Mark = tuple[int, int, int]  # caches.VolumeCaches.mark(): lookups found, missed, builds so far


def _mark(integ: ProbeIntegrator) -> Mark:
    """Where this process's cache counters stand ((0, 0, 0) without caches)."""
    return integ.cache.mark() if integ.cache is not None else (0, 0, 0)


def _since(integ: ProbeIntegrator, mark: Mark) -> Tally | None:
    """What this process's caches added since `mark` (lookups, builds), for the parent."""
    return integ.cache.since(mark) if integ.cache is not None else None


def _merge(integ: ProbeIntegrator, tally: Tally | None) -> None:
    """Add a child process's Tally to this process's cache counters."""
    if integ.cache is not None and tally is not None:
        integ.cache.merge(tally)


def _child_unit(unit: WorkUnit) -> tuple[UnitResult, Tally | None]:
    """One unit in a child: its result and what it added to the caches' counters."""
    if _FORKED is None:
        raise RuntimeError("_child_unit runs only in a ProcessEngine's forked processes")
    integ, volumes, origin, adaptive = _FORKED
    mark = _mark(integ)
    if unit.adaptive:
        res = run_unit(integ, volumes[unit.volume], origin, unit, 1, None, **adaptive)
    else:
        res = run_unit(integ, volumes[unit.volume], origin, unit, 1)
    return res, _since(integ, mark)


class ProcessEngine:
    """Work units on `workers` processes forked from this one (engine interface of
    distributed.LocalEngine: trace, unit_paths, close)."""

    def __init__(self, integ: ProbeIntegrator, origin: Vectors, workers: int):
        self.integ, self.origin, self.workers = integ, np.asarray(origin, np.float64), max(1, int(workers))
        self.restarts = 0

    def unit_paths(self, total_paths: int) -> int:
        """Paths per unit: about UNITS_PER_WORKER units per process, at most UNIT_PATHS."""
        per = total_paths // (UNITS_PER_WORKER * self.workers)
        return int(min(UNIT_PATHS, max(integrate.PATHS_PER_CHUNK, per)))

    def trace(
        self, units: list[WorkUnit], volumes: dict[str, LightVolume], tick: Tick, **adaptive: Unpack[Stopping]
    ) -> dict[str, VolumeResults]:
        """Run the units; tick(n) after each (it may raise to stop: the processes are ended)."""
        global _FORKED
        out = {p: VolumeResults(v) for p, v in volumes.items()}
        tracer = self.integ.tracer
        _prepare(self.integ)
        _FORKED = (self.integ.with_threads(1), volumes, self.origin, adaptive)  # one process, one thread
        try:
            with warnings.catch_warnings():  # Python >= 3.12 warns of fork() beside threads: the children
                warnings.simplefilter("ignore", DeprecationWarning)  # only trace (no locks of other threads)
                pool = multiprocessing.get_context("fork").Pool(min(self.workers, len(units)), _child_start)
            with pool:
                pending = [(u, pool.apply_async(_child_unit, (u,))) for u in units]
                while pending:
                    tick(0)
                    pending[0][1].wait(0.05)
                    left = []
                    for u, job in pending:
                        if job.ready():
                            res, tally = job.get()
                            out[u.volume].add(res)
                            tracer.count(res.rays)
                            _merge(self.integ, tally)
                            tick(u.stop - u.start)
                        else:
                            left.append((u, job))
                    pending = left
        finally:
            _FORKED = None
        return out

    def close(self) -> None:
        pass


_ROUND_INTEG: ProbeIntegrator | None = None  # the integrator RoundPool's children see


def _round_start() -> None:
    _quiet_child()


def _round_chunk(
    pts: Vectors,
    ids: NDArray[np.int64],
    receiver: str,
    volume_index: int,
    round_index: int,
    idx: int,
    deadline: float | None,
) -> tuple[NDArray[np.float64] | None, int, Tally | None]:
    """One chunk of a round in a RoundPool child: (replicate means or None past the deadline, rays
    traced, what it added to the caches' counters)."""
    integ = _ROUND_INTEG
    if integ is None:
        raise RuntimeError("_round_chunk runs only in a RoundPool's forked processes")
    if deadline is not None and time.perf_counter() > deadline:
        return None, 0, None
    rays0 = integ.tracer.rays
    mark = _mark(integ)
    means = integ.chunk_means(pts, ids, receiver, volume_index, round_index, idx)
    return means, integ.tracer.rays - rays0, _since(integ, mark)


class RoundPool:
    """The chunks of an adaptive bake's rounds (one volume: one work unit) on `workers`
    processes forked from this one; set as ProbeIntegrator.pool.  Each chunk's numbers come
    from its own keys, so the results are those of the integrator's threads, bit for bit."""

    def __init__(self, integ: ProbeIntegrator, workers: int):
        global _ROUND_INTEG
        self.integ = integ
        _prepare(integ)
        _ROUND_INTEG = integ
        try:
            with warnings.catch_warnings():  # Python >= 3.12 warns of fork() beside threads (see ProcessEngine)
                warnings.simplefilter("ignore", DeprecationWarning)
                self._pool = multiprocessing.get_context("fork").Pool(max(1, int(workers)), _round_start)
        finally:
            _ROUND_INTEG = None

    def chunks(
        self,
        points: Vectors,
        chunks: list[tuple[int, NDArray[np.int64]]],
        receiver: str,
        volume_index: int,
        round_index: int,
        progress: Tick | None,
        deadline: float | None,
    ) -> Iterator[tuple[NDArray[np.int64], NDArray[np.float64]]]:
        """Yield (ids, replicate means) per chunk (idx, ids) in order; progress(0) while waiting
        and progress(len(ids)) after each (it may raise to stop)."""
        jobs = [
            (
                ids,
                self._pool.apply_async(
                    _round_chunk, (points[ids], ids, receiver, volume_index, round_index, idx, deadline)
                ),
            )
            for idx, ids in chunks
        ]
        for ids, job in jobs:
            while not job.ready():
                if progress:
                    progress(0)
                job.wait(0.05)
            means, rays, tally = job.get()
            self.integ.tracer.count(rays)
            _merge(self.integ, tally)
            if means is None:
                continue
            yield ids, means
            if progress:
                progress(len(ids))

    def close(self) -> None:
        self._pool.terminate()
        self._pool.join()
