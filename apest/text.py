"""Plain-text tables for the terminal: the one renderer every command's table goes through,
and the one way a count is written (:func:`group_digits`).

The first row is the header; a line of dashes under each column follows it;
columns are two spaces apart, left-aligned unless named in ``right``, and no line
ends in spaces.

>>> print(table([("wheel", "estimate", "state"), ("FL", "0.401", "valid"), ("FR", "-", "init")],
...             right={1}))
wheel  estimate  state
-----  --------  -----
FL        0.401  valid
FR            -  init
"""

from __future__ import annotations

from collections.abc import Collection, Sequence


def table(rows: Sequence[Sequence[str]], right: Collection[int] = ()) -> str:
    """``rows`` (the header first) as aligned text; ``right``: columns aligned right."""
    if not rows:
        return ""
    n = len(rows[0])
    widths = [max(len(r[i]) for r in rows) for i in range(n)]

    def line(cells: Sequence[str]) -> str:
        out = (
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )
        return "  ".join(out).rstrip()

    lines = [line(r) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def group_digits(n: int) -> str:
    """``55 314``: thousands apart by a space, as the reports and the tables write them.

    >>> group_digits(1234567)
    '1 234 567'
    """
    return f"{n:,}".replace(",", " ")
