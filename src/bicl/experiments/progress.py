"""One progress display for the long commands (``bicl train``, ``bicl reproduce``): a rich bar on
stderr when it is a terminal, plain log lines when it is not (CI, ``| tee``), nothing when
disabled."""

from __future__ import annotations

import time
from collections.abc import Callable

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.progress import Progress as RichProgress


class Progress:
    """A bar over ``total`` units (``unit`` names them), with a status text after it.

    ``mode`` is ``bar`` (a terminal), ``log`` (not a terminal: the caller's :meth:`log` lines
    stand in for the bar) or ``off``. :meth:`message` prints in both visible modes.
    """

    def __init__(
        self,
        enabled: bool,
        total: int,
        *,
        label: str,
        unit: str,
        start: int = 0,
        status: str = "",
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.console = Console(stderr=True)
        self.mode = "off" if not enabled else ("bar" if self.console.is_terminal else "log")
        self.total, self.clock = total, clock
        # (time, completed) of the first, second and latest update: the rate is measured from
        # the second on, because the first interval includes compilation
        self._marks: list[tuple[float, int]] = []
        self._bar = None
        if self.mode == "bar":
            self._bar = RichProgress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn(unit),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[status]}"),
                console=self.console,
            )
            self._task = self._bar.add_task(
                label, total=max(total, 1), completed=start, status=status
            )
            self._bar.start()

    def update(self, completed: int, status: str | None = None) -> None:
        """Move the bar to ``completed`` units (and its status text, if given)."""
        mark = (self.clock(), completed)
        self._marks = self._marks[:2] + [mark]
        if self._bar is not None:
            fields = {} if status is None else {"status": status}
            self._bar.update(self._task, completed=completed, **fields)

    def eta_s(self) -> float | None:
        """Seconds left at the rate since the second update (None before it, or when done)."""
        marks = self._marks[1:] if len(self._marks) > 2 else self._marks[-2:]
        if len(marks) < 2 or marks[-1][1] <= marks[0][1] or marks[-1][1] >= self.total:
            return None
        rate = (marks[-1][0] - marks[0][0]) / (marks[-1][1] - marks[0][1])
        return rate * (self.total - marks[-1][1])

    def describe(self, label: str) -> None:
        """Change the label in front of the bar."""
        if self._bar is not None:
            self._bar.update(self._task, description=label)

    def log(self, text: str) -> None:
        """A line only when there is no bar to show the same (``log`` mode)."""
        if self.mode == "log":
            self.console.print(text, highlight=False, markup=False)

    def message(self, text: str) -> None:
        """A line above the bar, or a log line; nothing when off."""
        if self.mode != "off":
            self.console.print(text, highlight=False, markup=False)

    def close(self) -> None:
        """Stop the bar (idempotent)."""
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
