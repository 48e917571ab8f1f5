"""The one exception type the CLI turns into a one-line message."""
from __future__ import annotations


class BakeError(Exception):
    """A user-facing failure: the message names the file or prim at fault."""
