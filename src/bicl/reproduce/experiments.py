"""What the paper's experiments train: the settings, the cells and the route presets that the
targets (:mod:`bicl.reproduce.targets`, `docs/reproduce.md`) share.

A **target** (``table1``, ``fig-alignment``, ``fig-route-baselines``, ``table2``; one module each
under :mod:`bicl.reproduce.targets`) is a list of **cells**; one cell is one
:func:`bicl.experiments.runner.train` call, i.e. one vmapped, compiled program over ``seeds x c``
runs of one algorithm on one environment. A target builds its cells from :class:`Settings`
(``Target.cells``); nothing here trains or writes anything.

Budgets. The paper gives no episode count. Its penalty schedule (``penalty_rate = 2e-3``,
``h = 3000``) reaches ``c_k = 0.9975 c`` at episode 6000, and the trainer's default budget is 6000,
so the route targets use **6000** episodes. Table II reports convergence episodes of up to
6.44e3 (QMIX), and our convergence episode (`docs/training.md`) needs 10 evaluation points
after it, so the graph target uses **10000** episodes (convergence detectable up to episode 8000
at one evaluation every 200). ``--episodes`` overrides both, and then scales the schedule with
the budget (see :meth:`Settings.train_config`): a 2000-episode Table I has its midpoint at
episode 1000.

Quick mode (``--quick``, a smoke test of the whole pipeline, *not* a reproduction):
``QUICK`` below, exactly: 2 seeds, 160 episodes, an evaluation every 16 episodes (11 evaluation
points, the fewest that make a convergence episode defined) with 10 executions each, the schedule
scaled to the budget (``h = 3000 * E / 6000``, ``penalty_rate = 2e-3 * 6000 / E``, so ``c_k``
follows the same S-curve over the short run), no naive/random reference teams inside the runs,
and only the first 2 of the 15 frozen graphs per Table II configuration. Environments are never
changed.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Mapping, Sequence
from typing import Any

from bicl.errors import BiclError
from bicl.learners.qmix import QMIXConfig
from bicl.tasks.registry import expand

#: the c the paper uses for Bi-CL in the baseline comparisons ("the R-Gaps are small")
BASELINE_C = 10.0
#: baselines take no c: their runs get c = 0, which they do not read
NO_C = (0.0,)
#: the schedule of the paper: beta_c and h of c_k = c / (1 + exp(-beta_c (k - h)))
PAPER_PENALTY_RATE = 2e-3
PAPER_H = 3000.0
#: the route targets' episode budget (see the module docstring for why)
ROUTE_EPISODES = 6000
# algorithms with a QMIX learner (config group ``qmix``) whose epsilon scales with the budget
EPSILON_ALGOS = ("bicl", "qmix")  # Bi-CL through its graph (discrete-move) upper level only
#: the route presets of Table I and the route comparison figure, in the paper's row order
ROUTE_PRESETS: tuple[str, ...] = ("N3_M3", "N4_M4", "N5_M4", "N5_M4*")

#: the full-run training settings shared by every cell (runner ``config=`` keys)
FULL_CONFIG: dict[str, Any] = {
    "eval_every": 200,
    "eval_episodes": 30,
    "penalty_rate": PAPER_PENALTY_RATE,
    "h": PAPER_H,
}


@dataclasses.dataclass(frozen=True)
class QuickMode:
    """The ``--quick`` smoke settings (documented in the module docstring and docs)."""

    seeds: int = 2
    episodes: int = 160
    eval_every: int = 16
    eval_episodes: int = 10
    graphs: int = 2
    reference: bool = False  # the naive/random teams cost a compile per cell


QUICK = QuickMode()


@dataclasses.dataclass(frozen=True)
class Settings:
    """What the user asked for; ``None`` = the target's default (paper or quick)."""

    seeds: int | None = None
    episodes: int | None = None
    seed: int = 0
    quick: bool = False
    graphs: int | None = None  # frozen graphs per Table II configuration
    presets: tuple[str, ...] | None = None  # route presets (default: all four)
    graph_configs: tuple[str, ...] | None = None  # e.g. ("sparse_3_5",); default all eight
    config: Mapping[str, Any] | None = None  # extra runner config for every cell (tests, tuning)
    overrides: Mapping[str, Any] | None = None  # environment parameters of every cell (tests)
    alignment_preset: str = "N4_M4"  # the alignment figure's preset (the paper's: N4_M4)
    observability_preset: str = "N5_M4"  # the observability figure's preset

    def resolved_seeds(self) -> int:
        return self.seeds if self.seeds is not None else (QUICK.seeds if self.quick else 3)

    def budget(self, default: int) -> int:
        """The episode budget of a target whose paper budget is ``default``."""
        if self.episodes is not None:
            return self.episodes
        return QUICK.episodes if self.quick else default

    def train_config(
        self,
        episodes: int,
        default: int = ROUTE_EPISODES,
        algo: str = "bicl",
        discrete_moves: bool = False,
    ) -> dict[str, Any]:
        """The runner ``config=`` of a cell of ``algo`` with ``episodes`` episodes (the
        target's paper budget is ``default``). A budget other than the paper's scales the
        schedule with it (``h = 3000 E / default``, ``penalty_rate = 2e-3 default / E``), so
        ``c_k`` follows the paper's S-curve over the run instead of never rising. QMIX's
        epsilon (Bi-CL's upper level on ``discrete_moves`` tasks, and the QMIX baseline)
        decays over ``min(3000, E / 2)`` episodes, so a short run is not still exploring at its
        end. A cell whose learner has no epsilon gets no such key: an unused key would still
        make its settings differ from an equal training's and stop run directories serving
        both (route Bi-CL's Table I and route-comparison cells)."""
        scale = default / episodes
        schedule = {"penalty_rate": PAPER_PENALTY_RATE * scale, "h": PAPER_H / scale}
        if not self.quick:
            cfg = {**FULL_CONFIG, **schedule}
        else:
            # quick: the schedule over the short run, midpoint at half (ROUTE_EPISODES basis)
            scale = ROUTE_EPISODES / episodes
            cfg = {
                "eval_every": QUICK.eval_every,
                "eval_episodes": QUICK.eval_episodes,
                "penalty_rate": PAPER_PENALTY_RATE * scale,
                "h": PAPER_H / scale,
                "reference": QUICK.reference,
            }

        uses_epsilon = algo == "qmix" or (algo in EPSILON_ALGOS and discrete_moves)
        if uses_epsilon and episodes // 2 < QMIXConfig.eps_decay_episodes:
            cfg["qmix.eps_decay_episodes"] = max(episodes // 2, 1)
        cfg.update(self.config or {})
        return cfg


@dataclasses.dataclass(frozen=True)
class Cell:
    """One training: one ``runner.train`` call, its run directory ``OUT/<target>/<name>``."""

    target: str
    name: str
    env: str
    algo: str
    c: tuple[float, ...]
    seeds: int
    seed: int
    episodes: int
    config: Mapping[str, Any]
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    # the table's keys (``preset``; ``density``, ``robots``, ``nodes``, ``graph``) and
    # ``bench_group``: cells whose environments share one throughput measurement (default: env)
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def path(self) -> str:
        """``<target>/<name>``, relative to the output root."""
        return f"{self.target}/{self.name}"

    @functools.cached_property
    def envs(self) -> list[str]:
        """The environments the cell trains on: its one, or a group's members (a pattern or
        list of names, ``docs/training.md``)."""
        return expand(self.env)

    @property
    def runs(self) -> int:
        return self.seeds * len(self.c) * len(self.envs)

    def train_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`bicl.experiments.runner.train` (without ``out``)."""
        return {
            "env": self.env,
            "algo": self.algo,
            "c": list(self.c),
            "seeds": self.seeds,
            "seed": self.seed,
            "episodes": self.episodes,
            "overrides": dict(self.overrides),
            "config": dict(self.config),
        }

    @property
    def settings_key(self) -> str:
        """Everything but ``c`` and the environment, canonical."""
        kwargs = self.train_kwargs()
        kwargs.pop("c")
        kwargs.pop("env")
        return _canon(kwargs)

    def same_training(self, other: Cell) -> bool:
        """True if ``other``'s runs include all of this cell's (same settings, c a superset,
        the same environment or a group that has it): then ``other``'s run directory can serve
        this cell."""
        return (
            set(self.c) <= set(other.c)
            and self.settings_key == other.settings_key
            and self.env in other.envs
        )


def _canon(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def dir_name(preset: str) -> str:
    """A route preset as a directory name (``N5_M4*`` -> ``N5_M4s``, the registry's alias)."""
    return preset.replace("*", "s")


METHOD_NAMES = {"maddpg": "MADDPG", "qmix": "QMIX", "mappo": "MAPPO"}


def method_name(algo: str, c: float) -> str:
    """The label a (algorithm, c) pair has in tables and plots."""
    return f"Bi-CL (c={c:g})" if algo == "bicl" else METHOD_NAMES.get(algo, algo)


def check_preset(preset: str) -> str:
    """``preset`` if it is one of :data:`ROUTE_PRESETS`, else a :class:`BiclError`."""
    if preset not in ROUTE_PRESETS:
        raise BiclError(f"unknown route preset {preset!r}; choose from {', '.join(ROUTE_PRESETS)}")
    return preset


def presets(settings: Settings) -> tuple[str, ...]:
    """The route presets ``settings`` asks for (default all four, in the paper's order)."""
    return tuple(check_preset(p) for p in settings.presets or ROUTE_PRESETS)


def route_cell(
    target: str, name: str, preset: str, algo: str, c: Sequence[float], settings: Settings
) -> Cell:
    """A cell of ``algo`` on ``route/<preset>`` at the route budget."""
    episodes = settings.budget(ROUTE_EPISODES)
    return Cell(
        target=target,
        name=name,
        env=f"route/{preset}",
        algo=algo,
        c=tuple(float(v) for v in c),
        seeds=settings.resolved_seeds(),
        seed=settings.seed,
        episodes=episodes,
        config=settings.train_config(episodes, ROUTE_EPISODES, algo),
        overrides=dict(settings.overrides or {}),
        meta={"preset": preset},
    )
