"""``bicl reproduce`` (issue 7): every target's declared files and columns, skipping and resuming
a grid, the bootstrap CI, claims computed from the numbers, and bad input.

Compilation dominates, so the whole file trains one tiny grid once (module fixture): every target
in quick mode cut down to one route preset (N3_M3, 15-step horizon; the alignment figure on the
same preset, so it reuses Table I's cell), one graph configuration with one graph, 2 seeds, 48
episodes. The baselines (MADDPG, QMIX, MAPPO) are registered as Bi-CL stand-ins here, always:
these tests check the reproduction machinery, the baselines have their own tests, and the
stand-ins share compiled programs, which keeps this file within a few minutes on two loaded cores.
"""

from __future__ import annotations

import csv
import json
import shutil

import jax
import numpy as np
import pytest

from bicl.analysis.stats import bootstrap_ci
from bicl.cli import main
from bicl.errors import BiclError
from bicl.reproduce import Settings, reproduce, targets
from bicl.reproduce.cells import CELL_COLUMNS
from bicl.reproduce.claims import spearman
from bicl.reproduce.extras import extras_key
from bicl.reproduce.report import build_report
from bicl.reproduce.targets import TARGETS, order
from bicl.reproduce.targets.table1 import claims_reduced_sensing, claims_table1
from bicl.solvers.alignment import penalty_schedule

SETTINGS = Settings(
    quick=True,
    episodes=48,
    presets=("N3_M3",),
    alignment_preset="N3_M3",
    observability_preset="N3_M3",
    graphs=1,
    graph_configs=("sparse_3_5",),
    # checkpoint at every evaluation point, so a cell can be rolled back to an earlier one
    config={
        "eval_episodes": 4,
        "batch_size": 16,
        "buffer_size": 256,
        "warmup": 32,
        "checkpoint_every": 1,
        "updates_per_step": 1,
        # the value quick mode gives the QMIX learners of a 48-episode cell, set for every cell:
        # then the stand-ins of one task compile one program (the MAPPO stand-in, which would
        # get no such key, loads Table II's Bi-CL program instead of compiling its own)
        "qmix.eps_decay_episodes": 24,
    },
    overrides={"max_steps": 15},
)
STAND_INS = ("maddpg", "qmix", "mappo")
WALL_COLUMNS = {"wall_s", "run_episodes_per_s", "env_steps_per_s"}


@pytest.fixture(scope="module", autouse=True)
def stand_ins():
    from bicl.algos import base

    saved = dict(base.ALGORITHMS)
    for name in STAND_INS:
        base.ALGORITHMS[name] = "bicl.algos.bicl:BiCL"
    yield
    base.ALGORITHMS.clear()
    base.ALGORITHMS.update(saved)


@pytest.fixture(scope="module", autouse=True)
def small_programs_cached(compile_cache):
    """Cells with the same shapes load each other's programs, the small ones included."""
    min_time = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # the small ones add up
    yield
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_time)


@pytest.fixture(scope="module")
def grid(tmp_path_factory, stand_ins, compile_cache):
    out = tmp_path_factory.mktemp("reproduce") / "out"
    result = reproduce("all", out, SETTINGS, progress=False, extras=False, command="pytest")
    return out, result


def _csv(path):
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.reader(fh))


# ---------------------------------------------------------------------------------------------
# files and columns


def test_every_declared_file_with_its_columns(grid):
    out, result = grid
    for name in order():
        target = TARGETS[name]
        for file, columns in target.outputs.items():
            path = out / name / file
            assert path.is_file() and path.stat().st_size > 0, path
            if file.endswith(".csv"):
                rows = _csv(path)
                assert tuple(rows[0]) == columns, path
                assert len(rows) > 1, path
            elif file == "cells.json":
                records = json.loads(path.read_text())
                assert records and all(tuple(r) == columns for r in records)
            elif file.endswith(".png"):
                assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "REPORT.md").is_file()
    assert result["grid"].diverged == {}


def test_cells_hold_per_seed_values_and_their_bootstrap_ci(grid):
    out, _ = grid
    records = json.loads((out / "table1" / "cells.json").read_text())
    assert [r["c"] for r in records] == [0.0, 1.0, 5.0, 10.0, 50.0]
    for r in records:
        assert r["seeds"] == 2 and len(r["t_reward_per_seed"]) == 2
        assert r["t_reward_mean"] == pytest.approx(np.mean(r["t_reward_per_seed"]))
        lo, hi = bootstrap_ci(r["t_reward_per_seed"])
        assert (r["t_reward_ci_lo"], r["t_reward_ci_hi"]) == (lo, hi)
        gaps = np.subtract(r["rl_reward_per_seed"], r["t_reward_per_seed"])
        assert r["r_gap_per_seed"] == pytest.approx(gaps.tolist())
        assert r["episodes"] == 48 and r["run_dir"] == "table1/N3_M3"
    # the values are the runner's: the last evaluation point of each seed
    summary = json.loads((out / "table1" / "N3_M3" / "summary.json").read_text())
    finals = {(run["c"], run["seed_index"]): run["t_reward"] for run in summary["runs"]}
    for r in records:
        assert r["t_reward_per_seed"] == [finals[(r["c"], s)] for s in range(2)]


def test_tables_in_the_paper_layout(grid):
    out, _ = grid
    t1 = (out / "table1" / "table1.md").read_text().splitlines()
    assert t1[0] == "| Environments | Metric | c=0 | c=1 | c=5 | c=10 | c=50 |"
    assert t1[2].startswith("| *N3_M3* | T-Reward |") and t1[3].startswith("|  | R-Gap |")
    tex = (out / "table1" / "table1.tex").read_text()
    assert r"\begin{tabular}" in tex and "N3\\_M3" in tex and r"\bottomrule" in tex
    t2 = (out / "table2" / "table2.md").read_text().splitlines()
    assert t2[0].startswith("| Graph | Robots/Nodes | T-Reward Bi-CL (c=10) | T-Reward MAPPO |")
    assert t2[2].startswith("| Sparse | *3/5* |")
    agg = _csv(out / "table2" / "table2_rows.csv")
    assert [row[3] for row in agg[1:]] == ["Bi-CL (c=10)", "MAPPO", "QMIX"]
    assert r"\multicolumn{3}{c}{T-Reward}" in (out / "table2" / "table2.tex").read_text()


def test_marl_eval_export_structure(grid):
    out, _ = grid
    data = json.loads((out / "table2" / "marl_eval.json").read_text())
    algos = data["graph"]["sparse_3_5/0"]
    assert set(algos) == {"bicl_c10", "mappo", "qmix"}
    shapes = set()
    for runs in algos.values():
        assert set(runs) == {"seed_0", "seed_1"}
        for steps in runs.values():
            keys = list(steps)
            assert keys[-1] == "absolute_metrics"
            assert keys[:-1] == [f"step_{k}" for k in range(len(keys) - 1)]
            assert [steps[k]["step_count"] for k in keys[:-1]] == [0, 16, 32, 48]
            for k in keys[:-1]:
                assert set(steps[k]) == {"step_count", "return", "rl_reward", "r_gap"}
                assert all(len(v) == 1 for m, v in steps[k].items() if m != "step_count")
            assert steps["absolute_metrics"]["return"] == steps[keys[-2]]["return"]
            shapes.add(len(keys))
    assert len(shapes) == 1  # marl-eval needs the same steps for every algorithm and run
    t1 = json.loads((out / "table1" / "marl_eval.json").read_text())
    assert set(t1["route"]["N3_M3"]) == {f"bicl_c{c}" for c in (0, 1, 5, 10, 50)}


def test_report_sections_and_computed_verdicts(grid):
    out, _ = grid
    text = (out / "REPORT.md").read_text()
    assert "Quick smoke run" in text
    for name in order():
        assert f"## {TARGETS[name].title}" in text
    assert "| N3_M3 | 0 |" in text and "51.83" in text  # ours beside the paper's
    claims = [line for line in text.splitlines() if line.startswith("| table1 |")]
    assert len(claims) == 5
    # the grid has N3_M3 only: the reduced-sensing claim (N5_M4* vs N5_M4) cannot be checked
    assert "**not checked (a cell is missing)**" in claims[-1] and "N5_M4*" in claims[-1]
    allowed = ("held", "did not hold", "partly held", "not checked")
    for line in claims:
        verdict = line.split("**")[1]
        assert verdict.startswith(allowed), line
    assert "![alignment figure](fig-alignment/fig_alignment.png)" in text


def test_fig_alignment_and_bicl_baseline_cell_reuse_table1(grid):
    out, result = grid
    status = {f"{r['target']}/{r['cell']}": r for r in result["grid"].records}
    assert status["fig-alignment/N3_M3"]["status"] == "reuse"
    assert status["fig-alignment/N3_M3"]["source"] == "table1/N3_M3"
    assert status["fig-route-baselines/N3_M3-bicl"]["source"] == "table1/N3_M3"
    assert not (out / "fig-alignment" / "N3_M3").exists()  # nothing trained twice
    curves = _csv(out / "fig-route-baselines" / "curves.csv")
    assert {row[1] for row in curves[1:]} == {"Bi-CL (c=10)", "MADDPG", "QMIX"}


# ---------------------------------------------------------------------------------------------
# skipping and resuming


def _strip_wall(rows):
    head = rows[0]
    keep = [i for i, h in enumerate(head) if h not in WALL_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


def _drop_wall(records):
    return [{k: v for k, v in r.items() if k not in WALL_COLUMNS} for r in records]


def _roll_back(run_dir, episode):
    """Leave ``run_dir`` as an interruption after ``episode`` does: the checkpoint of that
    episode is the latest, later ones and summary.json are gone."""
    from bicl.experiments.rundir import checkpoint_name

    ckpts = run_dir / "checkpoints"
    name = checkpoint_name(episode)
    for folder in ckpts.iterdir():
        if folder.is_dir() and folder.name > name:
            shutil.rmtree(folder)
    points = len(json.loads((ckpts / name / "history.json").read_text()))
    (ckpts / "latest.json").write_text(
        json.dumps({"name": name, "episode": episode, "eval_points": points})
    )
    (run_dir / "summary.json").unlink()


def test_rerun_skips_finished_cells_and_resumes_an_interrupted_one(grid, tmp_path, monkeypatch):
    out, _ = grid
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    # Table II's cells are trained by their configuration's group (one program per method)
    cell = copy / "table2" / "sparse_3_5-qmix"
    _roll_back(cell, 32)

    from bicl.experiments import runner

    calls = []
    real_train, real_resume = runner.train, runner.resume
    monkeypatch.setattr(
        runner, "train", lambda *a, **k: calls.append("train") or real_train(*a, **k)
    )
    monkeypatch.setattr(
        runner, "resume", lambda out, **k: calls.append(("resume", out)) or real_resume(out, **k)
    )
    # Table II's grid: two finished groups, the interrupted one, and the cells they serve
    result = reproduce("table2", copy, SETTINGS, progress=False, extras=False, command="pytest")
    assert calls == [("resume", cell)]
    status = {r["cell"]: (r["status"], r["source"]) for r in result["grid"].records}
    assert status == {
        "sparse_3_5-bicl": ("done", "table2/sparse_3_5-bicl"),
        "sparse_3_5-mappo": ("done", "table2/sparse_3_5-mappo"),
        "sparse_3_5-qmix": ("resumed, trained", "table2/sparse_3_5-qmix"),
        "sparse_3_5-g00-bicl": ("reuse", "table2/sparse_3_5-bicl"),
        "sparse_3_5-g00-mappo": ("reuse", "table2/sparse_3_5-mappo"),
        "sparse_3_5-g00-qmix": ("reuse", "table2/sparse_3_5-qmix"),
    }
    for file in TARGETS["table2"].outputs:
        if file == "cells.json":
            mine, theirs = (
                json.loads((root / "table2" / file).read_text()) for root in (copy, out)
            )
            assert _drop_wall(mine) == _drop_wall(theirs)
        elif file.endswith((".md", ".tex", ".json")):
            assert (copy / "table2" / file).read_text() == (out / "table2" / file).read_text()
        elif file.endswith(".csv"):
            assert _strip_wall(_csv(copy / "table2" / file)) == _strip_wall(
                _csv(out / "table2" / file)
            )
    # resumed bit-identically
    sha = lambda root: json.loads(
        (root / "table2" / "sparse_3_5-qmix" / "summary.json").read_text()
    )["params_sha256"]
    assert sha(copy) == sha(out)


def test_other_settings_in_a_cell_folder_are_refused_unless_forced(grid, tmp_path):
    out, _ = grid
    copy = tmp_path / "out"
    shutil.copytree(out / "table1", copy / "table1")
    other = Settings(**{**SETTINGS.__dict__, "seeds": 3})
    with pytest.raises(BiclError, match="other settings.*--force"):
        reproduce("table1", copy, other, progress=False, extras=False)
    # --force would retrain: only check it gets past planning (the plan says restart)
    from bicl.reproduce.run import plan

    plans = plan([TARGETS["table1"]], other, copy, force=True)
    assert [p.status for p in plans] == ["restart"] and "seeds" in plans[0].reason


# ---------------------------------------------------------------------------------------------
# statistics and claims


def test_bootstrap_ci_matches_plain_numpy_percentile_bootstrap():
    values = np.array([51.83, 53.01, 53.44, 53.17, 52.13, 47.9, 55.2])
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(values), size=(10_000, len(values)))
    means = values[idx].mean(axis=1)
    expected = np.percentile(means, [2.5, 97.5])
    assert bootstrap_ci(values) == pytest.approx(tuple(expected), abs=1e-12)
    assert bootstrap_ci([3.0]) == (3.0, 3.0)


def _table1_rows(gaps, t_rewards, rl_rewards=None):
    rows = []
    for preset in ("N3_M3", "N4_M4"):
        for k, c in enumerate((0.0, 1.0, 5.0, 10.0, 50.0)):
            rl = (rl_rewards or [t + g for t, g in zip(t_rewards, gaps, strict=True)])[k]
            rows.append(
                {
                    "target": "table1",
                    "preset": preset,
                    "c": c,
                    "t_reward_mean": t_rewards[k],
                    "rl_reward_mean": rl,
                    "r_gap_mean": gaps[k],
                    "r_gap_ci_lo": gaps[k] - 0.1,
                    "r_gap_ci_hi": gaps[k] + 0.1,
                }
            )
    return rows


def test_table1_verdicts_follow_the_numbers():
    paper_like = claims_table1(
        _table1_rows([4.0, 1.5, -0.9, -0.4, -0.1], [42.1, 42.0, 44.1, 47.4, 43.6])
    )
    assert [c.verdict for c in paper_like] == ["held", "did not hold", "held", "held"]
    flipped = claims_table1(_table1_rows([0.0, 0.5, 1.0, 2.0, 3.0], [50.0, 45.0, 44.0, 43.0, 60.0]))
    assert [c.verdict for c in flipped] == ["did not hold", "did not hold"] * 2
    assert "Spearman" in flipped[0].evidence[0]
    assert claims_table1([])[0].verdict.startswith("not checked")


def test_reduced_sensing_verdict_follows_the_numbers():
    """The paper's N5_M4* numbers against N5_M4 hold; swapping the presets does not; a missing
    preset is not checked."""
    from bicl.reproduce.targets.table1 import PAPER_TABLE1

    def rows(star, full):
        out = []
        for preset, paper in (("N5_M4*", star), ("N5_M4", full)):
            for k, c in enumerate((0.0, 1.0, 5.0, 10.0, 50.0)):
                g = PAPER_TABLE1[paper]["r_gap"][k]
                t = PAPER_TABLE1[paper]["t_reward"][k]
                ci = {"r_gap_mean": g, "r_gap_ci_lo": g - 0.5, "r_gap_ci_hi": g + 0.5}
                out.append({"preset": preset, "c": c, "t_reward_mean": t, **ci})
        return out

    (paper,) = claims_reduced_sensing(rows("N5_M4*", "N5_M4"))
    assert paper.verdict == "held" and "6.54" in paper.evidence[1]
    (swapped,) = claims_reduced_sensing(rows("N5_M4", "N5_M4*"))
    assert swapped.verdict == "did not hold"
    (missing,) = claims_reduced_sensing(rows("N5_M4*", "N5_M4")[:5])
    assert missing.verdict.startswith("not checked")


def test_ranks_average_ties():
    assert spearman([0, 1, 5, 10, 50], [0.97, 0.0, 0.0, 0.0, 0.0]) < 0


# ---------------------------------------------------------------------------------------------
# command line


def test_cli_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, monkeypatch):
    from bicl.algos import base

    out = tmp_path / "out"
    assert main(["reproduce", "table1", "--seeds", "0", "--out", str(out)]) == 2
    assert "--seeds must be >= 1" in capsys.readouterr().err
    monkeypatch.delitem(base.ALGORITHMS, "maddpg")
    assert main(["reproduce", "fig-route-baselines", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "maddpg" in err and "not available" in err
    with pytest.raises(SystemExit) as exit_info:
        main(["reproduce", "table3", "--out", str(out)])
    assert exit_info.value.code == 2
    assert not out.exists()


def test_cli_report_only_on_an_empty_folder(tmp_path, capsys):
    assert main(["reproduce", "all", "--report-only", "--out", str(tmp_path / "none")]) == 0
    assert "nothing to report" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()


def test_cell_columns_cover_the_report_needs():
    for column in ("t_reward_ci_lo", "r_gap_per_seed", "optimum", "optimality_gap", "wall_s"):
        assert column in CELL_COLUMNS


def test_cli_ctrl_c_names_the_cell_and_exits_130(tmp_path, capsys, monkeypatch):
    from bicl.experiments import runner

    def interrupted(*args, **kwargs):
        raise runner.TrainingInterrupted(
            "interrupted at episode 16 of 160; checkpoint saved in X; continue with: bicl train"
        )

    monkeypatch.setattr(runner, "train", interrupted)
    out = tmp_path / "out"
    assert main(["reproduce", "table1", "--quick", "--no-progress", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "table1/N3_M3: interrupted at episode 16 of 160" in err
    assert "run the same bicl reproduce command again" in err
    cells = json.loads((out / "table1" / "grid.json").read_text())["cells"]
    assert [c["status"] for c in cells] == ["interrupted"]


def test_optimum_and_gap_columns_come_from_the_extras(grid, tmp_path):
    """The exact optimum and reference teams (computed by the driver with --extras, cached in
    extras.json) reach every row of their environment, with the optimality gap
    (optimum - T) / |optimum|; the report computes none of them."""
    out, _ = grid
    copy = tmp_path / "out"
    shutil.copytree(out / "table1", copy / "table1")
    # seeded values (computing them needs --extras): the report reads the cache as it stands
    key = extras_key(TARGETS["table1"].cells(SETTINGS)[0])
    assert key == 'route/N3_M3 {"max_steps": 15}'  # the overrides are part of the key
    (copy / "extras.json").write_text(json.dumps({key: {"optimum": -28.38, "naive": -35.14}}))
    build_report(copy, SETTINGS, targets=[TARGETS["table1"]])
    for r in json.loads((copy / "table1" / "cells.json").read_text()):
        assert r["optimum"] == -28.38
        assert r["optimality_gap"] == pytest.approx((-28.38 - r["t_reward_mean"]) / 28.38)
        assert r["naive"] == -35.14
    assert "| N3_M3 | 0 |" in (copy / "REPORT.md").read_text()
    # extras handed in by the driver take the cache's place
    build_report(copy, SETTINGS, targets=[TARGETS["table1"]], extras={key: {"optimum": -20.0}})
    assert {r["optimum"] for r in json.loads((copy / "table1" / "cells.json").read_text())} == {
        -20.0
    }


def test_budget_scales_the_schedule_and_the_paper_budget_keeps_it():
    t1, t2 = TARGETS["table1"], TARGETS["table2"]
    paper = {c.config["h"] for c in t1.cells(Settings())} | {
        c.config["h"] for c in t2.cells(Settings(graph_configs=("dense_3_5",), graphs=1))
    }
    assert paper == {3000.0}
    for cell in t1.cells(Settings(episodes=2000)):
        assert cell.config["h"] == pytest.approx(1000.0)
        assert cell.config["penalty_rate"] == pytest.approx(6e-3)
    (cell, *_) = t2.cells(Settings(episodes=2000, graph_configs=("dense_3_5",), graphs=1))
    assert cell.config["h"] == pytest.approx(600.0)
    assert cell.config["penalty_rate"] == pytest.approx(1e-2)

    # the library's schedule with each cell's own h and penalty_rate: a short run follows the
    # paper run's S-curve (same c_k / c at the same fraction of the run, the midpoint included)
    def share(cell, episode):
        return float(penalty_schedule(episode, 1.0, cell.config["penalty_rate"], cell.config["h"]))

    graph = {"graph_configs": ("dense_3_5",), "graphs": 1}
    for target, extra in ((t1, {}), (t2, graph)):
        (paper_cell, *_) = target.cells(Settings(**extra))
        short = target.cells(Settings(episodes=2000, **extra))
        assert short and all(cell.episodes == 2000 for cell in short)
        for cell in short:
            for frac in (0.0, 0.25, paper_cell.config["h"] / paper_cell.episodes, 0.75, 1.0):
                paper_share = share(paper_cell, frac * paper_cell.episodes)
                assert share(cell, frac * 2000) == pytest.approx(paper_share, rel=1e-5), frac
            assert share(cell, cell.config["h"]) == 0.5
    (route_cell, *_) = t1.cells(Settings())
    assert share(route_cell, 6000) == pytest.approx(0.9975, abs=1e-4)  # the paper's end value
    assert share(route_cell, 0) == pytest.approx(0.0025, abs=1e-4)
    rate, h = route_cell.config["penalty_rate"], route_cell.config["h"]
    assert float(penalty_schedule(6000, 10.0, rate, h)) == pytest.approx(10 * 0.9975, abs=1e-3)
    assert float(penalty_schedule(6000, 0.0, rate, h)) == 0.0  # c = 0: no penalty at all


def test_cli_chooses_presets_and_graph_configurations(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["reproduce", "table1", "--presets", "N9_M9", "--out", str(out)]) == 2
    assert "unknown route preset 'N9_M9'" in capsys.readouterr().err
    assert main(["reproduce", "table2", "--graph-configs", "dense_9_9", "--out", str(out)]) == 2
    assert "unknown graph configuration 'dense_9_9'" in capsys.readouterr().err
    assert not out.exists()
    cells = TARGETS["table1"].cells(Settings(presets=("N5_M4*",)))
    assert {c.env for c in cells} == {"route/N5_M4*"}


def test_short_budgets_scale_qmix_epsilon_for_qmix_learners_only():
    from bicl.reproduce.experiments import Settings

    short = Settings(episodes=2000)
    assert short.train_config(2000, 10000, "qmix")["qmix.eps_decay_episodes"] == 1000
    assert short.train_config(2000, 10000, "bicl", True)["qmix.eps_decay_episodes"] == 1000
    # route Bi-CL's upper level is the actor-critic: no epsilon key, so its cells keep matching
    # equal trainings (Table I's runs serve the route comparison's Bi-CL cells)
    assert "qmix.eps_decay_episodes" not in short.train_config(2000, 6000, "bicl")
    assert short.train_config(2000, 6000, "qmix")["qmix.eps_decay_episodes"] == 1000
    assert "qmix.eps_decay_episodes" not in short.train_config(2000, 10000, "mappo")
    assert "qmix.eps_decay_episodes" not in short.train_config(2000, 6000, "maddpg")
    # the paper budgets keep the learner's own 3000-episode decay
    assert "qmix.eps_decay_episodes" not in Settings().train_config(6000, 6000, "bicl")
    assert "qmix.eps_decay_episodes" not in Settings().train_config(10000, 10000, "qmix")
    # the keys a cell gets are valid configuration for its algorithm
    from bicl.experiments.runner import resolve

    plan = resolve(
        "graph/dense_3_5/0", "qmix", episodes=2000, config=short.train_config(2000, 10000, "qmix")
    )
    assert plan.algo.cfg.qmix.eps_decay_episodes == 1000  # (the module stands BiCL in)


# ---------------------------------------------------------------------------------------------
# a target is one module

TOY_MODULE = '''
"""A toy target: Table I's N3_M3 training at two of its c (so a finished grid serves it)."""

from bicl.reproduce.claims import Claim, verdict
from bicl.reproduce.experiments import route_cell
from bicl.reproduce.targets.base import Target
from bicl.experiments.rundir import atomic_write_text


def cells(settings):
    return [route_cell("toy", "N3_M3", "N3_M3", "bicl", (0.0, 50.0), settings)]


def write(results, folder):
    atomic_write_text(folder / "toy.md", f"{len(results.rows)} rows\\n")


def claims(results):
    by_c = {r["c"]: r for r in results.rows}
    held = [by_c[50.0]["r_gap_mean"] <= by_c[0.0]["r_gap_mean"]]
    return [Claim("toy", "toy claim: R-Gap at c = 50 at most c = 0's", verdict(held), [])]


TARGET = Target(
    name="toy",
    title="Toy target: N3_M3 at c = 0 and 50",
    paper="nowhere",
    algos=("bicl",),
    episodes=6000,
    build=cells,
    files={"toy.md": ()},
    write=write,
    section=lambda results, out: [f"toy rows: {len(results.rows)}", ""],
    claims=claims,
)
'''


@pytest.fixture
def toy_target(tmp_path, monkeypatch):
    """The module above, registered like the built-in ones (``targets.load``), then removed."""
    import sys

    folder = tmp_path / "toy_pkg"
    folder.mkdir()
    (folder / "toy_target.py").write_text(TOY_MODULE)
    monkeypatch.syspath_prepend(str(folder))
    target = targets.load("toy_target")
    yield target
    del targets.TARGETS["toy"]
    sys.modules.pop("toy_target", None)


def test_builtin_targets_come_from_their_modules():
    import importlib

    names = [importlib.import_module(m).TARGET.name for m in targets.MODULES]
    assert names == [
        "table1",
        "fig-alignment",
        "fig-route-baselines",
        "table2",
        "fig-observability",
    ]
    assert order() == tuple(names) and tuple(TARGETS) == tuple(names)
    assert targets.choices() == (*names, "all")
    with pytest.raises(BiclError, match="exists already"):
        targets.register(TARGETS["table1"])


def test_a_new_target_module_reaches_the_registry_cli_grid_and_report(
    grid, toy_target, tmp_path, capsys
):
    out, _ = grid
    # registry, order and the command line's choices follow the module
    assert order()[-1] == "toy" and targets.choices()[-2:] == ("toy", "all")
    assert targets.targets_of("all")[-1] is toy_target
    assert main(["reproduce", "toy", "--report-only", "--out", str(tmp_path / "none")]) == 0
    assert "nothing to report" in capsys.readouterr().err
    # the grid: Table I's finished cell serves it, nothing trains
    copy = tmp_path / "out"
    shutil.copytree(out, copy)
    from bicl.reproduce.run import plan

    (p,) = plan([toy_target], SETTINGS, copy, force=False)
    assert (p.status, p.source) == ("reuse", "table1/N3_M3")
    # the report: its files, its section after the built-in ones, its claim
    report = build_report(copy, SETTINGS, targets=[toy_target])
    assert [r["c"] for r in report["toy"].rows] == [0.0, 50.0]
    for file in toy_target.outputs:
        assert (copy / "toy" / file).is_file(), file
    assert (copy / "toy" / "toy.md").read_text() == "2 rows\n"
    cells = json.loads((copy / "toy" / "cells.json").read_text())
    assert {r["run_dir"] for r in cells} == {"table1/N3_M3"}
    text = (copy / "REPORT.md").read_text()
    assert text.index(f"## {TARGETS['table2'].title}") < text.index("## Toy target")
    assert "toy rows: 2" in text
    assert any(line.startswith("| toy | toy claim:") for line in text.splitlines())
