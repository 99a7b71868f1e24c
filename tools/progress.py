"""What the tools show a person: a progress bar on stderr, drawn only on a terminal (replays and
sweeps), and rows of text in aligned columns (sweep's table, the scenario list, the replay's diff)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def aligned(rows: Sequence[Sequence[str]], indent: str = "") -> list[str]:
    """``rows`` as lines, each column padded to its widest cell and two spaces apart; the last column
    is not padded (no line ends in spaces)."""
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]) - 1)]
    return [
        (indent + "  ".join([*(cell.ljust(w) for cell, w in zip(row, widths, strict=False)), row[-1]])).rstrip()
        for row in rows
    ]


class ProgressBar:
    """One self-overwriting line on a terminal; nothing elsewhere."""

    def __init__(self, total: int, enabled: bool | None = None) -> None:
        self.total, self._last = max(total, 1), -1
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def show(self, done: int, text: str = "") -> None:
        percent = 100 * done // self.total
        if self.enabled and percent != self._last:
            self._last = percent
            bar = "#" * (percent // 4)
            print(f"\r[{bar:<25}] {percent:3d}% {done}/{self.total} {text}", end="", file=sys.stderr, flush=True)

    def end(self) -> None:
        if self.enabled:
            print(file=sys.stderr, flush=True)
