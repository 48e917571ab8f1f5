"""What a read of the stage approximated or ignored, counted once per kind.

`Tally.add(kind, n)` counts; `lines()` renders "2 materials with an unsupported shader baked
with their fallback" style sentences, in first-seen order.  Kinds are sentence templates with
`{n}` and a `{s}` plural suffix (or a (singular, plural) pair of templates).
"""

from __future__ import annotations


class Tally:
    def __init__(self) -> None:
        self._counts: dict[str | tuple[str, str], int] = {}

    def add(self, kind: str | tuple[str, str], n: int = 1) -> None:
        if n > 0:
            self._counts[kind] = self._counts.get(kind, 0) + int(n)

    def lines(self) -> list[str]:
        out = []
        for kind, n in self._counts.items():
            if isinstance(kind, tuple):
                out.append((kind[0] if n == 1 else kind[1]).format(n=n))
            else:
                out.append(kind.format(n=n, s="" if n == 1 else "s"))
        return out
