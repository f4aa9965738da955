"""What a reproduction target is: one table or figure of the paper, described by itself."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path

from bicl.reproduce.cells import COMMON_OUTPUTS, CellData
from bicl.reproduce.claims import Claim
from bicl.reproduce.experiments import Cell, Settings


@dataclasses.dataclass
class Results:
    """One target's finished cells as its report sees them."""

    data: list[CellData]
    rows: list[dict]  # ``cells.CELL_COLUMNS``, one per (cell, c)
    n_cells: int  # cells the target has under the settings (finished or not)
    extras: dict  # the ``extras.json`` entries of its environments
    diverged: dict[str, str]  # cell path -> why it is left out
    table: list[dict] | None = None  # the target's aggregate rows (``Target.aggregate``)


def _no_scale(settings: Settings) -> float:
    return 1.0


@dataclasses.dataclass(frozen=True)
class Target:
    """A paper table or figure: the cells it trains and everything its report holds.

    ``build`` makes its cells from the settings; ``files`` maps each file it writes into
    ``OUT/<name>/`` besides the common ones (``cells.COMMON_OUTPUTS``) to its declared columns:
    the CSV header, or ``()`` for a picture or a rendered table. ``write`` writes those files,
    ``section`` returns its lines of ``REPORT.md`` (between its heading and its cost table) and
    ``claims`` its checked claims; ``aggregate`` (optional) turns the per-cell rows into the
    target's own rows (``Results.table``). ``episodes`` is the paper budget of its cells and
    ``full_scale`` how many times its full-settings grid exceeds a quick run's cells beyond
    that (a quick run's projection of the full run).
    """

    name: str
    title: str
    paper: str  # where the paper shows it
    algos: tuple[str, ...]
    episodes: int
    build: Callable[[Settings], list[Cell]]
    files: Mapping[str, tuple[str, ...]]
    write: Callable[[Results, Path], None]
    section: Callable[[Results, Path], list[str]]
    claims: Callable[[Results], list[Claim]]
    aggregate: Callable[[list[dict]], list[dict]] | None = None
    full_scale: Callable[[Settings], float] = _no_scale
    #: cells that only train: each one program over a group of this target's cells' training
    #: (a configuration's graphs as data), whose run directory then serves those cells
    groups: Callable[[Settings], list[Cell]] | None = None

    def training_groups(self, settings: Settings) -> list[Cell]:
        return [] if self.groups is None else self.groups(settings)

    @property
    def outputs(self) -> dict[str, tuple[str, ...]]:
        """Every file of ``OUT/<name>/`` with its declared columns (common ones first)."""
        return {**COMMON_OUTPUTS, **self.files}

    def cells(self, settings: Settings) -> list[Cell]:
        return self.build(settings)
