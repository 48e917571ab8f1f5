"""Opening stages with errors that name the file instead of a traceback.

A stage that does not compose cleanly (missing sublayer, reference or payload) is refused: a
bake of half a scene would be silently wrong.  USD's own diagnostics printed while opening are
captured and folded into that one-line error.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import sys
import tempfile
from collections.abc import Iterator

from pxr import Sdf, Tf, Usd

from usdlightvol.errors import BakeError
from usdlightvol.usd import composition

log = logging.getLogger("usdlightvol")


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Redirect file descriptor 2 (where USD prints warnings) into a buffer we can read."""
    sys.stderr.flush()
    saved = os.dup(2)
    buf = tempfile.TemporaryFile(mode="w+b")
    os.dup2(buf.fileno(), 2)
    text: list[str] = []
    try:
        yield text
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        buf.seek(0)
        text.append(buf.read().decode(errors="replace"))
        buf.close()


def check_path_name(path: str | os.PathLike[str], what: str = "file") -> None:
    """BakeError unless path is a name OpenUSD and the file system can take: not empty, valid
    UTF-8 (USD's strings are UTF-8; a name with undecodable bytes arrives as surrogates), and
    not a loop of symbolic links."""
    text = os.fspath(path)
    if not text:
        raise BakeError(f"the {what} path is empty")
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        shown = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        raise BakeError(
            f"{shown}: the {what} path is not valid UTF-8, which OpenUSD needs; rename the file or folder"
        ) from None
    try:
        os.stat(text)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise BakeError(f"{text}: the {what} is a loop of symbolic links") from None


def open_stage(path: str, strict: bool = False) -> Usd.Stage:
    """Open a stage; composition errors a bake survives stay for read_scene to warn about
    (composition.check), others raise, and under strict all raise."""
    path = os.fspath(path)
    check_path_name(path, "stage")
    if not os.path.exists(path):
        raise BakeError(f"{path}: no such file")
    if not os.path.isfile(path):
        raise BakeError(f"{path}: not a file")
    if not os.access(path, os.R_OK):
        raise BakeError(f"{path}: not readable")
    with _captured_stderr() as diag:
        try:
            layer = Sdf.Layer.FindOrOpen(path)
            stage = Usd.Stage.Open(layer) if layer else None
            errors = list(stage.GetCompositionErrors()) if stage else []
        except Tf.ErrorException as e:
            layer, stage, errors = None, None, [e]
    for line in "".join(diag).splitlines():
        if line.strip():
            log.debug("usd: %s", line.strip())
    if layer is not None and layer.dirty:
        raise BakeError(
            f"{path}: this process holds unsaved changes to it; save them first, or bake the live "
            "Usd.Stage (usdlightvol.bake(stage))"
        )
    if layer is None or stage is None:
        detail = _first_line(errors[0]) if errors else "not a USD file, or malformed"
        raise BakeError(f"{path}: cannot read USD: {detail}")
    if errors:
        composition.check(stage, strict)
    return stage


def _first_line(e) -> str:
    """The useful part of a USD diagnostic: after the C++ location, without quotes."""
    text = str(e).strip()
    line = text.splitlines()[0].strip() if text else type(e).__name__
    if " : " in line:  # "Error in 'func' at line N in file F : 'message'"
        line = line.split(" : ", 1)[1]
    return line.strip().strip("'").strip()
