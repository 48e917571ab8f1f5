"""The exception types the CLI turns into a one-line message."""

from __future__ import annotations


class BakeError(Exception):
    """A user-facing failure: the message names the file, prim or argument at fault."""


class BakeCancelled(BakeError):
    """The bake was stopped (cancel event set, Ctrl-C, SIGTERM) before it wrote anything."""


class BakeBusy(BakeError):
    """Another bake holds the advisory lock on the same output."""
