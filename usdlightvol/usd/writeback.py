"""Authoring the bake's results into a layer, and atomic file writes.

Attributes are authored with the Sdf API (one change block) as overs in the target layer.
Every file is first written to a temporary name in its final folder and renamed only when the
whole bake has succeeded; files it replaces are hard-linked aside until every rename has worked
and are put back if one fails, so a failed or interrupted bake leaves the input and any earlier
results as they were and no partial output behind.  Replaced files keep their mode and owner.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import os
import re
import shutil
import signal
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Literal

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, Vt

from usdlightvol.errors import BakeBusy, BakeCancelled, BakeError
from usdlightvol.usd import schema


def check_replaceable(path: str | Path, what: str = "output") -> None:
    """BakeError unless path is absent or a regular file this process may write: a folder, a
    device or a read-only file (no write permission bit, even for root) is never replaced."""
    path = Path(path)
    if path.is_dir():
        raise BakeError(f"{path}: the {what} is a folder; name a layer file (for example {path / 'baked.usda'})")
    if not path.exists():
        if path.is_symlink():
            raise BakeError(f"{path}: the {what} is a dangling symbolic link")
        return
    if not path.is_file():
        raise BakeError(f"{path}: the {what} is not a regular file")
    mode = path.stat().st_mode
    if not (mode & 0o222) or not os.access(path, os.W_OK):
        raise BakeError(
            f"{path}: the {what} is read-only (mode {oct(mode & 0o777)}); it is not replaced: "
            "make it writable or bake with -o / output= to a new layer"
        )


def output_path(path: str | os.PathLike[str], what: str, protected: Iterable[str | os.PathLike[str]] = ()) -> Path:
    """The absolute path a command may write its `what` to, by the one output policy of every
    command that writes (bake -o, preview, slices, export-runtime): BakeError, one line, when
    path is a symbolic link (an output is never written through one: the link's target is
    somebody's file), a folder or a read-only file (check_replaceable), or one of `protected`
    (the command's inputs: the stage's layers and the data files it references)."""
    p = Path(os.fspath(path))
    if p.is_symlink():
        raise BakeError(
            f"{p}: the {what} is a symbolic link (to {os.readlink(p)}); outputs are never written through "
            "a link: name a new file"
        )
    real = Path(os.path.abspath(p)).parent.resolve() / p.name
    check_replaceable(real, what)
    for q in protected:
        if real == Path(os.fspath(q)).resolve():
            raise BakeError(f"{p}: the {what} would replace {q}, which this command reads; name another file")
    return real


def export_layer(layer: Sdf.Layer, tmp: str, final: str | os.PathLike[str]) -> None:
    """layer.Export(tmp), with USD's write errors (a full disk, ...) as a one-line BakeError
    naming the final file."""
    try:
        ok = layer.Export(tmp)
    except Tf.ErrorException as e:
        found = re.search(r" : '([^']*)'", str(e))  # USD's first error: "... : 'Error occurred ...'"
        reason = found.group(1) if found else (str(e).strip().splitlines() or ["unknown error"])[0]
        raise BakeError(f"{os.fspath(final)}: cannot write the layer: {reason[:200]}") from None
    if not ok:
        raise BakeError(f"{os.fspath(final)}: cannot write the layer")


def stage_files(stage: Usd.Stage) -> list[str]:
    """Every file a stage reads: its layers and the assets its light-volume attributes resolve to
    (atlas, VDBs), which no command's output may replace."""
    files = [layer.realPath for layer in stage.GetUsedLayers() if layer.realPath]
    for prim in stage.Traverse():
        if not (schema.has_light_volume_api(prim) or schema.has_point_light_volume_api(prim)):
            continue  # only these prims author data files: a large stage's other prims are not read
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if (
                name.startswith(("lightVolume:", "pointLightVolume:"))
                and attr.GetTypeName() == Sdf.ValueTypeNames.Asset
            ):
                value = attr.Get()
                if isinstance(value, Sdf.AssetPath) and value.resolvedPath:
                    files.append(value.resolvedPath)
    return files


def _keep_mode(tmp: Path, final: Path) -> None:
    """Give tmp the permission bits (and owner and group, where allowed) of the file it replaces."""
    st = final.stat()
    os.chmod(tmp, st.st_mode & 0o7777)
    try:
        os.chown(tmp, st.st_uid, st.st_gid)
    except OSError:
        pass  # not permitted: the writer keeps ownership


def _backup(final: Path) -> Path:
    """A hard link (or, where links fail, a copy) of final: final itself is never moved."""
    backup = final.with_name(f".{final.name}.bak-{uuid.uuid4().hex[:8]}")
    try:
        os.link(final, backup)
    except OSError:
        shutil.copy2(final, backup)
    return backup


# signals held back while the renames of a commit run: Python handlers that only note them are
# installed for that time (main thread only, where Python runs signal handlers; a process-wide
# signal mask cannot do it, since any other thread may take the signal), and a noted signal is
# raised again with the old handler once the renames are undone
_HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _HeldSignal(Exception):
    """A held-back signal arrived during the renames: undo them."""


@contextlib.contextmanager
def _signals_held() -> Iterator[Callable[[], bool]]:
    """Note SIGINT, SIGTERM and SIGHUP instead of acting on them; yields a check of whether one
    arrived (one the old handler ignores does not count).  On leaving, the old handlers come back
    and each noted signal is raised again, so it acts as it would have, after the commit."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    noted: list[signal.Signals] = []
    previous = {n: signal.getsignal(n) for n in _HELD}
    for n in _HELD:
        signal.signal(n, lambda signum, frame: noted.append(signal.Signals(signum)))
    try:
        yield lambda: any(previous[n] != signal.SIG_IGN for n in noted)
    finally:
        for n, handler in previous.items():
            signal.signal(n, signal.SIG_DFL if handler is None else handler)
        for n in dict.fromkeys(noted):
            if previous[n] != signal.SIG_IGN:
                signal.raise_signal(n)


def _undo(replaced: list[tuple[Path, Path | None, Path]]) -> None:
    """Put every replaced file back, newest first.  Whether a file was renamed is read from the
    file system (its temporary name is gone), so an interruption at any instant, even right
    after os.replace returned, is undone correctly."""
    for final, backup, tmp in reversed(replaced):
        try:
            if tmp.exists():  # not renamed: the final file is still the old one
                if backup is not None:
                    backup.unlink(missing_ok=True)
            elif backup is not None:
                os.replace(backup, final)
            else:
                final.unlink(missing_ok=True)
        except OSError:
            pass


class AtomicFiles:
    """with AtomicFiles() as files: tmp = files.reserve(final) ... ; renamed on success.

    A reserved file is written to a temporary name beside it; on success each one replaces its
    final path with one rename (keeping the replaced file's mode and owner); if any rename
    fails the earlier ones are undone from hard-link backups.  Nothing but the reserved paths
    is ever moved or removed; folders and read-only files are refused (check_replaceable)."""

    def __init__(self) -> None:
        self.pending: list[tuple[Path, Path]] = []

    def reserve(self, final: str | Path) -> str:
        """A temporary path beside final to write to; it replaces final when the block succeeds."""
        final = Path(final)
        check_replaceable(final)
        tmp = final.with_name(f".{final.stem}.tmp-{uuid.uuid4().hex[:8]}{final.suffix}")
        self.pending.append((tmp, final))
        return str(tmp)

    def __enter__(self) -> AtomicFiles:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> Literal[False]:  # exceptions are never swallowed
        if exc_type is not None:
            self._cleanup()
            return False
        with _signals_held() as pending:
            done = self._replace_all(pending)
        # leaving the block raises a held signal again: its handler raises (Ctrl-C, SIGTERM in the CLI)
        if not done:  # or does not (a handler that returns): the undone commit is still a stop
            raise BakeCancelled("stopped by a signal while the outputs were renamed; every file is as it was")
        return False

    def _replace_all(self, pending: Callable[[], bool]) -> bool:
        """Rename every reserved file onto its final path (data files first, the layer last),
        or none: on any exception, or a signal held back during the renames, undo them all.
        False when a held signal undid them."""
        replaced: list[tuple[Path, Path | None, Path]] = []  # (final, backup, tmp)
        try:
            for tmp, final in self.pending:
                if not tmp.exists():
                    raise BakeError(f"{final}: nothing was written")
                check_replaceable(final)
                backup = None
                if final.exists():
                    _keep_mode(tmp, final)
                    backup = _backup(final)
                replaced.append((final, backup, tmp))
                os.replace(tmp, final)
            if pending():  # Ctrl-C, SIGTERM or SIGHUP during the renames: this bake did not happen
                raise _HeldSignal
        except BaseException as e:
            _undo(replaced)
            self._cleanup()
            if isinstance(e, _HeldSignal):
                return False  # the held signal is delivered when the mask is restored
            if not isinstance(e, OSError):
                raise
            raise BakeError(f"{e.filename or ''}: cannot write: {e.strerror}") from None
        for _, backup, _ in replaced:  # the point of no return
            if backup is not None:
                backup.unlink(missing_ok=True)
        return True

    def _cleanup(self) -> None:
        for tmp, _ in self.pending:
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass


def lock_dir() -> Path:
    """Folder of the advisory lock files: <tmp>/usdlightvol-locks (world-writable, sticky)."""
    folder = Path(tempfile.gettempdir()) / "usdlightvol-locks"
    try:
        folder.mkdir(mode=0o1777, exist_ok=True)
        if folder.stat().st_uid == os.getuid():
            os.chmod(folder, 0o1777)
    except OSError:
        pass
    return folder


@contextlib.contextmanager
def output_lock(path: str | Path):
    """An exclusive advisory lock (fcntl.flock) on an output layer for the length of a bake.

    The lock file lives in lock_dir(), named by a hash of the output's absolute path, so no
    file is ever added beside the user's; the kernel drops the lock when the process ends
    (even on SIGKILL).  A second bake of the same output does not wait: it raises BakeBusy
    naming the output and the process holding it."""
    key = hashlib.sha1(str(Path(path).resolve()).encode()).hexdigest()[:20]
    lock_path = lock_dir() / f"{key}.lock"
    try:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield  # no lock possible here (read-only temp folder): bake unlocked
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
            raise BakeBusy(
                f"{path}: another bake is writing this output ({holder}); wait for it to finish, "
                "or choose another output"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"process {os.getpid()}".encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def relative_asset(target: str | os.PathLike[str], layer_dir: str | os.PathLike[str], resolved: bool = False) -> str:
    """An asset path to target relative to layer_dir, always starting with "./" or "../";
    resolved: both paths are already absolute with symlinks followed (no file-system calls)."""
    if not resolved:
        target, layer_dir = Path(target).resolve(), Path(layer_dir).resolve()
    rel = os.path.relpath(target, layer_dir)
    rel = rel.replace(os.sep, "/")
    return rel if rel.startswith(".") else "./" + rel


def _value(type_name: Sdf.ValueTypeName, value):
    if type_name == Sdf.ValueTypeNames.Matrix3d:
        return Gf.Matrix3d(*map(float, np.asarray(value, np.float64).ravel()))
    if type_name == Sdf.ValueTypeNames.Matrix4d:
        return Gf.Matrix4d(*map(float, np.asarray(value, np.float64).ravel()))
    if type_name == Sdf.ValueTypeNames.Float3Array:
        return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(np.asarray(value, np.float64).reshape(-1, 3), np.float32))
    if type_name == Sdf.ValueTypeNames.Int3:
        return Gf.Vec3i(*map(int, value))
    if type_name == Sdf.ValueTypeNames.Float3:
        return Gf.Vec3f(*map(float, value))
    if type_name == Sdf.ValueTypeNames.Asset:
        return Sdf.AssetPath(value)
    return value


def author_volume(layer: Sdf.Layer, prim_path: str, values: dict) -> None:
    """values: attribute name -> (Sdf.ValueTypeName, value), authored as custom=False attrs."""
    spec = Sdf.CreatePrimInLayer(layer, Sdf.Path(prim_path))
    for name, (type_name, value) in values.items():
        attr = spec.attributes.get(name)
        if attr is None:
            attr = Sdf.AttributeSpec(spec, name, type_name)
        attr.default = _value(type_name, value)


def _rotation(world: np.ndarray) -> np.ndarray:
    """Orthogonal factor of the world matrix's 3x3 part (polar decomposition, row vectors)."""
    u, _, vt = np.linalg.svd(np.asarray(world, np.float64)[:3, :3])
    return u @ vt


def volume_values(
    *,
    world: np.ndarray,
    resolution,
    atlas_asset: str,
    vdb_asset: str,
    uvw,
    samples: int,
    rays: int,
    seconds: float,
    invalid: int,
    mean_l0,
    error: tuple[float, float],
) -> dict:
    """attribute name -> (Sdf.ValueTypeName, value) of every output the bake authors on a volume."""
    T = Sdf.ValueTypeNames
    return {
        schema.BAKED_RESOLUTION: (T.Int3, resolution),
        schema.WORLD_TO_LOCAL: (T.Matrix4d, np.linalg.inv(world)),
        schema.BAKED_ROTATION: (T.Matrix3d, _rotation(world)),
        schema.ATLAS_FILE: (T.Asset, atlas_asset),
        schema.UVW_MIN: (T.Float3Array, [u[0] for u in uvw]),
        schema.UVW_SCALE: (T.Float3Array, [u[1] for u in uvw]),
        schema.VDB_FILE: (T.Asset, vdb_asset),
        schema.STAT_SAMPLES: (T.Int, int(samples)),
        schema.STAT_RAYS: (T.Int64, int(rays)),
        schema.STAT_SECONDS: (T.Double, float(seconds)),
        schema.STAT_INVALID: (T.Int, int(invalid)),
        schema.STAT_MEAN_L0: (T.Float3, mean_l0),
        schema.STAT_ERROR_L0: (T.Float, float(error[0])),
        schema.STAT_ERROR_L1: (T.Float, float(error[1])),
    }
