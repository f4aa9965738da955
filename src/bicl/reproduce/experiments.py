"""Declarative definitions of the paper's experiments (`docs/reproduce.md`): which trainings
each table and figure needs, with which settings, and which files its report writes.

A **target** (``table1``, ``fig-alignment``, ``fig-route-baselines``, ``table2``) is a list of
**cells**; one cell is one :func:`bicl.training.runner.train` call, i.e. one vmapped, compiled
program over ``seeds x c`` runs of one algorithm on one environment. Cells are built from
:class:`Settings` by :func:`cells_of`; nothing here trains or writes anything.

Budgets. The paper gives no episode count. Its penalty schedule (``penalty_rate = 2e-3``,
``h = 3000``) reaches ``c_k = 0.9975 c`` at episode 6000, and the trainer's default budget is 6000,
so the route targets use **6000** episodes. Table II reports convergence episodes of up to
6.44e3 (QMIX), and our convergence episode (`docs/training.md`) needs 10 evaluation points
after it, so the
graph target uses **10000** episodes (convergence detectable up to episode 8000 at one evaluation
every 200). ``--episodes`` overrides both, and then scales the schedule with the budget (see
:meth:`Settings.train_config`): a 2000-episode Table I has its midpoint at episode 1000.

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
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from bicl.errors import BiclError

#: penalty scales of Table I / the alignment figure (paper §V-A)
TABLE1_C: tuple[float, ...] = (0.0, 1.0, 5.0, 10.0, 50.0)
#: the c the paper uses for Bi-CL in the baseline comparisons ("the R-Gaps are small")
BASELINE_C = 10.0
#: the schedule of the paper: beta_c and h of c_k = c / (1 + exp(-beta_c (k - h)))
PAPER_PENALTY_RATE = 2e-3
PAPER_H = 3000.0
#: episode budgets (see the module docstring for why)
ROUTE_EPISODES = 6000
# algorithms with a QMIX learner (config group ``qmix``) whose epsilon scales with the budget
EPSILON_ALGOS = ("bicl", "qmix")  # Bi-CL through its graph (discrete-move) upper level only
GRAPH_EPISODES = 10000
#: the route presets of Table I and the route comparison figure, in the paper's row order
ROUTE_PRESETS: tuple[str, ...] = ("N3_M3", "N4_M4", "N5_M4", "N5_M4*")
#: Table II: densities x (robots, nodes), in the paper's row order; 15 frozen graphs each
GRAPH_DENSITIES: tuple[str, ...] = ("sparse", "dense")
GRAPH_CONFIGS: tuple[tuple[int, int], ...] = ((3, 5), (3, 10), (5, 10), (5, 15))
GRAPHS_PER_CONFIG = 15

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
        from bicl.learners.qmix import QMIXConfig  # lazy: jax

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
    meta: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def path(self) -> str:
        """``<target>/<name>``, relative to the output root."""
        return f"{self.target}/{self.name}"

    @property
    def runs(self) -> int:
        return self.seeds * len(self.c)

    def train_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`bicl.training.runner.train` (without ``out``)."""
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
    def training_key(self) -> str:
        """Everything but ``c`` of the training, canonical: equal keys, same training."""
        kwargs = self.train_kwargs()
        kwargs.pop("c")
        return _canon(kwargs)

    def same_training(self, other: Cell) -> bool:
        """True if ``other``'s runs include all of this cell's (same settings, c a superset):
        then ``other``'s run directory can serve this cell."""
        return set(self.c) <= set(other.c) and self.training_key == other.training_key


def _canon(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def dir_name(preset: str) -> str:
    """A route preset as a directory name (``N5_M4*`` -> ``N5_M4s``, the registry's alias)."""
    return preset.replace("*", "s")


def graph_config_name(density: str, robots: int, nodes: int) -> str:
    return f"{density}_{robots}_{nodes}"


# ---------------------------------------------------------------------------------------------
# targets


@dataclasses.dataclass(frozen=True)
class Target:
    """A paper table or figure: its cells and the files its report writes.

    ``outputs`` maps each file (relative to ``OUT/<target>/``) to its declared columns: the CSV
    header, the keys of every JSON record, or ``()`` for a picture or a rendered table.
    """

    name: str
    title: str
    paper: str  # where the paper shows it
    algos: tuple[str, ...]
    outputs: Mapping[str, tuple[str, ...]]
    build: Callable[[Settings], list[Cell]]

    def cells(self, settings: Settings) -> list[Cell]:
        return self.build(settings)


#: columns of cells.csv / keys of each record of cells.json: one row per (cell, c)
CELL_COLUMNS: tuple[str, ...] = (
    "target",
    "cell",
    "env",
    "algo",
    "method",
    "c",
    "seeds",
    "episodes",
    "t_reward_mean",
    "t_reward_ci_lo",
    "t_reward_ci_hi",
    "t_reward_per_seed",
    "rl_reward_mean",
    "rl_reward_ci_lo",
    "rl_reward_ci_hi",
    "rl_reward_per_seed",
    "r_gap_mean",
    "r_gap_ci_lo",
    "r_gap_ci_hi",
    "r_gap_per_seed",
    "start_reward_mean",
    "convergence_episode",
    "convergence_per_seed",
    "t_convergence_episode",
    "optimum",
    "optimality_gap",
    "naive",
    "wall_s",
    "run_episodes_per_s",
    "env_steps_per_s",
    "params_sha256",
    "run_dir",
    "density",
    "robots",
    "nodes",
    "graph",
    "preset",
)
#: columns of table2 aggregated rows (table2_rows.csv): one row per (configuration, method)
TABLE2_COLUMNS: tuple[str, ...] = (
    "density",
    "robots",
    "nodes",
    "method",
    "graphs",
    "runs",
    "t_reward_mean",
    "t_reward_ci_lo",
    "t_reward_ci_hi",
    "t_reward_iqm",
    "convergence_mean",
    "converged_graphs",
    "optimum_mean",
    "optimality_gap_mean",
)
#: columns of curves.csv: the seed-mean learning curves behind the figures
CURVE_COLUMNS: tuple[str, ...] = (
    "cell",
    "method",
    "c",
    "episode",
    "rl_reward_mean",
    "rl_reward_lo",
    "rl_reward_hi",
    "t_reward_mean",
    "t_reward_lo",
    "t_reward_hi",
)
_COMMON_OUTPUTS: dict[str, tuple[str, ...]] = {
    "cells.csv": CELL_COLUMNS,
    "cells.json": CELL_COLUMNS,
    "marl_eval.json": (),
}


def _bicl_method(c: float) -> str:
    return f"Bi-CL (c={c:g})"


METHOD_NAMES = {"maddpg": "MADDPG", "qmix": "QMIX", "mappo": "MAPPO"}


def method_name(algo: str, c: float) -> str:
    """The label a (algorithm, c) pair has in tables and plots."""
    return _bicl_method(c) if algo == "bicl" else METHOD_NAMES.get(algo, algo)


def _presets(settings: Settings) -> tuple[str, ...]:
    chosen = settings.presets or ROUTE_PRESETS
    for p in chosen:
        if p not in ROUTE_PRESETS:
            raise BiclError(f"unknown route preset {p!r}; choose from {', '.join(ROUTE_PRESETS)}")
    return tuple(chosen)


def _route_cell(target, name, preset, algo, c, settings) -> Cell:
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


def _table1(settings: Settings) -> list[Cell]:
    return [
        _route_cell("table1", dir_name(p), p, "bicl", TABLE1_C, settings)
        for p in _presets(settings)
    ]


def _fig_alignment(settings: Settings) -> list[Cell]:
    p = settings.alignment_preset
    if p not in ROUTE_PRESETS:
        raise BiclError(f"unknown route preset {p!r}; choose from {', '.join(ROUTE_PRESETS)}")
    return [_route_cell("fig-alignment", dir_name(p), p, "bicl", TABLE1_C, settings)]


# baselines take no c: their runs get c = 0, which they do not read
_NO_C = (0.0,)


def _fig_route_baselines(settings: Settings) -> list[Cell]:
    cells = []
    for p in _presets(settings):
        cells.append(
            _route_cell(
                "fig-route-baselines", f"{dir_name(p)}-bicl", p, "bicl", (BASELINE_C,), settings
            )
        )
        for algo in ("maddpg", "qmix"):
            cells.append(
                _route_cell(
                    "fig-route-baselines", f"{dir_name(p)}-{algo}", p, algo, _NO_C, settings
                )
            )
    return cells


def _graph_configs(settings: Settings) -> list[tuple[str, int, int]]:
    every = [(d, r, n) for d in GRAPH_DENSITIES for r, n in GRAPH_CONFIGS]
    if not settings.graph_configs:
        return every
    names = {graph_config_name(*cfg): cfg for cfg in every}
    for name in settings.graph_configs:
        if name not in names:
            raise BiclError(f"unknown graph configuration {name!r}; choose from {', '.join(names)}")
    return [names[name] for name in settings.graph_configs]


def _table2(settings: Settings) -> list[Cell]:
    n_graphs = settings.graphs
    if n_graphs is None:
        n_graphs = QUICK.graphs if settings.quick else GRAPHS_PER_CONFIG
    if not 1 <= n_graphs <= GRAPHS_PER_CONFIG:
        raise BiclError(f"--graphs must be in [1, {GRAPHS_PER_CONFIG}], got {n_graphs}")
    episodes = settings.budget(GRAPH_EPISODES)
    cells = []
    for density, robots, nodes in _graph_configs(settings):
        cfg_name = graph_config_name(density, robots, nodes)
        for i in range(n_graphs):
            for algo, c in (("bicl", (BASELINE_C,)), ("mappo", _NO_C), ("qmix", _NO_C)):
                cells.append(
                    Cell(
                        target="table2",
                        name=f"{cfg_name}-g{i:02d}-{algo}",
                        env=f"graph/{cfg_name}/{i}",
                        algo=algo,
                        c=c,
                        seeds=settings.resolved_seeds(),
                        seed=settings.seed,
                        episodes=episodes,
                        config=settings.train_config(
                            episodes, GRAPH_EPISODES, algo, discrete_moves=True
                        ),
                        overrides=dict(settings.overrides or {}),
                        meta={"density": density, "robots": robots, "nodes": nodes, "graph": i},
                    )
                )
    return cells


TARGETS: dict[str, Target] = {
    "table1": Target(
        name="table1",
        title="Table I: T-Reward and R-Gap of Bi-CL for each penalty scale c (route task)",
        paper="Table I",
        algos=("bicl",),
        outputs={**_COMMON_OUTPUTS, "table1.md": (), "table1.tex": ()},
        build=_table1,
    ),
    "fig-alignment": Target(
        name="fig-alignment",
        title="Alignment figure: RL-Reward curves per c with T-Reward dashed (route N4_M4)",
        paper="Fig. 'Comparison of cumulative reward for different alignment penalties'",
        algos=("bicl",),
        outputs={**_COMMON_OUTPUTS, "curves.csv": CURVE_COLUMNS, "fig_alignment.png": ()},
        build=_fig_alignment,
    ),
    "fig-route-baselines": Target(
        name="fig-route-baselines",
        title="Route comparison: Bi-CL (c = 10) vs MADDPG vs QMIX learning curves",
        paper="Fig. 'Performance Comparisons in Different Scenarios'",
        algos=("bicl", "maddpg", "qmix"),
        outputs={**_COMMON_OUTPUTS, "curves.csv": CURVE_COLUMNS, "fig_route_baselines.png": ()},
        build=_fig_route_baselines,
    ),
    "table2": Target(
        name="table2",
        title="Table II: T-Reward and convergence of Bi-CL, MAPPO and QMIX on the graph task",
        paper="Table II",
        algos=("bicl", "mappo", "qmix"),
        outputs={
            **_COMMON_OUTPUTS,
            "table2_rows.csv": TABLE2_COLUMNS,
            "table2.md": (),
            "table2.tex": (),
        },
        build=_table2,
    ),
}
#: ``all`` runs the targets in this order: table1 first, so that fig-alignment and the Bi-CL
#: cells of fig-route-baselines can reuse its run directories
ORDER: tuple[str, ...] = ("table1", "fig-alignment", "fig-route-baselines", "table2")


def targets_of(name: str) -> list[Target]:
    """The targets a command-line name stands for (``all`` = every target, in ``ORDER``)."""
    if name == "all":
        return [TARGETS[n] for n in ORDER]
    if name not in TARGETS:
        raise BiclError(f"unknown target {name!r}; choose from {', '.join(ORDER)}, all")
    return [TARGETS[name]]


def check_algorithms(targets: Sequence[Target]) -> None:
    """A :class:`BiclError` naming every algorithm the targets need that is not registered."""
    from bicl.algos.base import ALGORITHMS

    missing = {}
    for t in targets:
        for algo in t.algos:
            if algo not in ALGORITHMS:
                missing.setdefault(algo, []).append(t.name)
    if missing:
        need = "; ".join(f"{a} (for {', '.join(ts)})" for a, ts in missing.items())
        raise BiclError(
            f"algorithms not available yet: {need}; registered: {', '.join(sorted(ALGORITHMS))} "
            "(bicl.algos.base.ALGORITHMS)"
        )
