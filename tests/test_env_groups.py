"""Instances of one task as data: padded graphs keep their dynamics, and a group of graphs
trained in one program gives each run what it gets trained alone on its (padded) graph."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bicl
from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL
from bicl.errors import BiclError
from bicl.rl.trainer import init_runs, make_chunk, stack_envs, stack_hparams
from bicl.solvers.lower_level import solve_guards

SMALL = TrainConfig(
    episodes=8,
    n_envs=2,
    eval_every=4,
    eval_episodes=2,
    batch_size=16,
    buffer_size=256,
    warmup=16,
    updates_per_step=1,
)


def _group():
    return [bicl.make("graph/sparse_3_5/0"), bicl.make("graph/dense_3_5/0")]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), steps=st.integers(0, 6))
def test_padded_graph_has_the_same_dynamics_and_rewards(seed, steps):
    """The sparse graph padded to the dense one's 7 edges: from states reached by random valid
    moves, the same transition, the same utility for every original guard choice, the same
    guard mask on the original guards (the padded ones never feasible), the same exact lower
    level and the same observation."""
    env, big = _group()
    padded = env.padded_to([env, big])
    assert padded.n_edges == big.n_edges > env.n_edges
    rng = np.random.default_rng(seed)
    s = env.reset(jax.random.PRNGKey(0))
    for _ in range(steps + 1):
        mask = np.asarray(env.move_mask(s))
        x = jnp.asarray([rng.choice(np.flatnonzero(m)) for m in mask], jnp.int32)
        y = jnp.asarray(rng.integers(0, env.n_guards, env.n_robots), jnp.int32)
        gm, gp = np.asarray(env.guard_mask(s, x)), np.asarray(padded.guard_mask(s, x))
        np.testing.assert_array_equal(gp[:, : env.n_guards], gm)
        assert not gp[:, env.n_guards :].any()
        assert float(padded.utility(s, x, y)) == float(env.utility(s, x, y))
        np.testing.assert_array_equal(padded.observe(s), env.observe(s))
        probs = jnp.full((env.n_robots, env.n_guards), 1.0 / env.n_guards)
        probs_p = jnp.pad(probs, ((0, 0), (0, padded.n_guards - env.n_guards)))
        y_star = solve_guards(env, s, x, probs, 0.0)
        np.testing.assert_array_equal(solve_guards(padded, s, x, probs_p, 0.0), y_star)
        nxt, nxt_p = env.transition(s, x), padded.transition(s, x)
        np.testing.assert_array_equal(nxt.node, nxt_p.node)
        s = nxt


def test_group_program_equals_each_graph_alone():
    """Two graphs x two seeds in one program (the graphs as data): the sparse graph's runs
    end with the parameters and metrics of the same seeds trained alone on that graph padded
    to the group (7 instead of 5 edges: the case where padding changes the shapes)."""
    group = _group()
    stacked = stack_envs([group[0], group[0], group[1], group[1]])
    padded = group[0].padded_to(group)
    algo = BiCL(group[1].padded_to(group), SMALL)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    hps = stack_hparams([HParams(c=1.0)] * 4)
    runs = init_runs(algo, jnp.concatenate([keys, keys]), hps, stacked)
    runs, metrics = make_chunk(algo, 2)(runs, hps)
    alone = BiCL(padded, SMALL)
    hp2 = stack_hparams([HParams(c=1.0)] * 2)
    r, m = make_chunk(alone, 2)(init_runs(alone, keys, hp2), hp2)
    got = jax.tree.map(lambda a: a[:2], runs.algo)
    for a, b in zip(jax.tree.leaves(got.eta), jax.tree.leaves(r.algo.eta), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(metrics["t_reward"][:2]), np.asarray(m["t_reward"]), 1e-5)
    assert int(runs.algo.episode[0]) == 4 and float(metrics["imitation_loss"][0]) > 0  # learned


def test_instances_that_cannot_share_a_program():
    with pytest.raises(BiclError, match="static description"):
        stack_envs([bicl.make("graph/dense_3_5/0"), bicl.make("graph/dense_3_10/0")])
    with pytest.raises(BiclError, match="static description"):
        stack_envs([bicl.make("route/N3_M3"), bicl.make("route/N4_M4")])


def test_bench_group_trains_the_same_runs_both_ways():
    """``bench group``'s two sides train the same runs: the frozen dense_3_5 graphs share their
    edge count, so padding only raises the guard bound and the returns agree."""
    from bicl.bench.group import bench_group

    r = bench_group("dense_3_5", graphs=2, seeds=1, episodes=16, eval_every=8)
    assert r["graphs"] == 2 and r["group_s"] > 0 and r["separate_s"] > 0
    assert r["group_ratio"] == pytest.approx(r["group_s"] / r["separate_s"])
    assert r["group_t_reward_mean"] == pytest.approx(r["separate_t_reward_mean"], abs=1e-4)


@pytest.mark.parametrize(
    "argv",
    [
        ["--env", "route/N3_M3"],
        ["--graphs", "16"],
        ["--episodes", "100"],
    ],
)
def test_bench_group_refuses_bad_input(argv, capsys):
    from bicl.cli import main

    assert main(["bench", "group", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err


# ---- a group through the runner: bicl train --env 'graph/dense_3_5/1[01]' ----------------

GROUP = "graph/dense_3_5/1[01]"  # graphs 10 and 11
#: the settings ``bicl reproduce table2`` gives an 8-episode quick cell with ``TABLE2_CONFIG``
#: (QMIX's epsilon over half the run, the library's networks): a dense_3_5 group of 2 graphs x
#: 2 seeds then compiles to the same programs here, in Table II's cells and in the baseline
#: group below (the graphs are data), so the persistent cache compiles each once
GROUP_CONFIG = {
    "n_envs": 2, "eval_every": 4, "eval_episodes": 2, "batch_size": 16, "buffer_size": 256,
    "warmup": 16, "updates_per_step": 1, "checkpoint_every": 1, "qmix.eps_decay_episodes": 4,
}  # fmt: skip
TABLE2_CONFIG = {
    k: v
    for k, v in GROUP_CONFIG.items()
    if k not in ("checkpoint_every", "qmix.eps_decay_episodes")
}


def _rows(path):
    from bicl.experiments.rundir import read_metrics_jsonl

    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_metrics_jsonl(path)]


@pytest.fixture(scope="module")
def group_runs(tmp_path_factory):
    """A group run (2 graphs x 2 seeds) trained for 8 episodes straight, and the same trained
    for 4 then resumed to 8."""
    from bicl.experiments import runner

    root = tmp_path_factory.mktemp("group")
    kw = dict(c=1.0, seeds=2, config=GROUP_CONFIG, progress=False)
    first = runner.train(GROUP, out=root / "resumed", episodes=4, **kw)
    resumed = runner.resume(root / "resumed", episodes=8, progress=False)
    full = runner.train(GROUP, out=root / "full", episodes=8, **kw)
    return first, resumed, full


def test_group_training_resumes_bit_identically_and_reports_each_member(group_runs):
    """A group run (one program): every run names its graph; the summary has one entry per
    graph with that graph's own optimum and naive team; resumed halfway it ends bit for bit as
    the uninterrupted run."""
    from bicl.analysis.optimum import optimum_return
    from bicl.analysis.reference import naive_team_return

    first, resumed, full = group_runs
    assert first.params_sha256 != full.params_sha256
    assert resumed.params_sha256 == full.params_sha256
    assert _rows(resumed.out / "metrics.jsonl") == _rows(full.out / "metrics.jsonl")
    s = full.summary
    names = ["graph/dense_3_5/10", "graph/dense_3_5/11"]
    assert [(r["env"], r["seed_index"]) for r in s["runs"]] == [
        (n, i) for n in names for i in range(2)
    ]
    assert [e["env"] for e in s["per_c"]] == names
    for e in s["per_c"]:
        env = bicl.make(e["env"])
        member = s["reference"]["members"][e["env"]]
        assert member["optimum"] == pytest.approx(optimum_return(env))
        assert member["naive"] == pytest.approx(naive_team_return(env, jax.random.PRNGKey(0))[0])
        runs = [r for r in s["runs"] if r["env"] == e["env"]]
        assert e["t_reward_mean"] == pytest.approx(np.mean([r["t_reward"] for r in runs]))
    opt = [s["reference"]["members"][n]["optimum"] for n in names]
    assert s["reference"]["optimum"] == pytest.approx(np.mean(opt))
    # the two graphs' runs differ (each trains on its own graph)
    assert s["per_c"][0]["t_reward_mean"] != s["per_c"][1]["t_reward_mean"]


def test_group_eval_uses_each_runs_graph(group_runs):
    """``bicl eval`` of a group run evaluates every run on its own graph: each run's T-Reward
    equals that run's checkpoint evaluated directly on its graph with the same key."""
    from bicl.experiments import runner
    from bicl.rl.evaluation import evaluate

    out = group_runs[2].out
    ev = runner.evaluate_run_dir(out, episodes=3, seed=5)
    plan, runs, _, _ = runner.load_run(out)
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    names = ["graph/dense_3_5/10"] * 2 + ["graph/dense_3_5/11"] * 2
    for i, name in enumerate(names):
        st = jax.tree.map(lambda a, i=i: a[i], runs)
        algo = plan.algo.on(st.env)
        want = float(evaluate(algo.env, algo.decentralised_policy(st.algo), keys[i], 3))
        assert ev["runs"][i]["env"] == name
        assert ev["runs"][i]["t_reward"] == pytest.approx(want)
    assert [e["env"] for e in ev["per_c"]] == ["graph/dense_3_5/10", "graph/dense_3_5/11"]


@pytest.mark.parametrize(
    "env, message",
    [
        ("graph/nothing_*", "no environment matches"),
        ("graph/dense_3_*/0", "cannot share one program"),
    ],
)
def test_bad_groups_are_one_line_errors(env, message, tmp_path, capsys):
    from bicl.cli import main

    out = tmp_path / "never"
    code = main(["train", "--env", env, "--seeds", "1", "--episodes", "8", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and "\n" not in err
    assert not out.exists()


def test_table2_cells_are_served_by_their_configurations_group(tmp_path):
    """``bicl reproduce table2`` with 2 graphs: one run directory per method trains both graphs
    x seeds in one program; each per-graph cell's numbers are its own graph's runs there."""
    import json

    from bicl.reproduce import Settings, reproduce

    settings = Settings(
        quick=True, episodes=8, graphs=2, graph_configs=("dense_3_5",), config=TABLE2_CONFIG
    )
    out = tmp_path / "out"
    reproduce("table2", out, settings, progress=False, extras=False, command="pytest")
    dirs = sorted(p.name for p in (out / "table2").iterdir() if p.is_dir())
    assert dirs == ["dense_3_5-bicl", "dense_3_5-mappo", "dense_3_5-qmix"]
    cells = json.loads((out / "table2" / "cells.json").read_text())
    assert len(cells) == 6
    for row in cells:
        group = out / "table2" / f"dense_3_5-{row['algo']}"
        summary = json.loads((group / "summary.json").read_text())
        mine = [r["t_reward"] for r in summary["runs"] if r["env"] == row["env"]]
        assert row["run_dir"] == f"table2/dense_3_5-{row['algo']}"
        assert row["t_reward_per_seed"] == pytest.approx(mine)
        assert row["graph"] in (0, 1) and row["env"] == f"graph/dense_3_5/{row['graph']}"


def test_group_names_and_registered_names_with_pattern_characters():
    """A registered name that contains a pattern character (``route/N5_M4*``) is that one
    environment, never a pattern; patterns and comma lists expand in registry order without
    repeats; a part that matches nothing is an error."""
    from bicl.errors import UnknownEnvError
    from bicl.experiments.config import resolve
    from bicl.tasks.registry import expand, is_pattern

    assert not is_pattern("route/N5_M4*") and expand("route/N5_M4*") == ["route/N5_M4*"]
    assert resolve("route/N5_M4*", episodes=200).member_names == ()
    assert expand("route/N5_M*") == ["route/N5_M4", "route/N5_M4*"]
    assert expand("graph/dense_3_5/1[01],graph/dense_3_5/10") == [
        "graph/dense_3_5/10",
        "graph/dense_3_5/11",
    ]
    assert len(expand("graph/dense_3_10/*")) == 15
    with pytest.raises(UnknownEnvError, match="no environment matches"):
        expand("graph/dense_3_5/0,graph/none_*")


def test_baseline_group_trains_and_evaluates_from_the_command_line(tmp_path, capsys):
    """A baseline (no c) over a group: its runs are (env, seed); ``bicl eval`` prints one mean
    row per member and exits 0."""
    import json

    from bicl.cli import main

    out = tmp_path / "qmix"
    sets = [f"--config={k}={json.dumps(v)}" for k, v in GROUP_CONFIG.items()]
    # 2 seeds: the shapes of Table II's QMIX group above, whose programs this run loads
    argv = ["train", "--env", GROUP, "--algo", "qmix", "--seeds", "2", "--episodes", "4"]
    assert main([*argv, *sets, "--out", str(out), "--no-progress"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert "c" not in summary and [e["env"] for e in summary["per_c"]] == [
        "graph/dense_3_5/10",
        "graph/dense_3_5/11",
    ]
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    table = capsys.readouterr().out
    assert table.count("mean") == 2 and "graph/dense_3_5/11" in table
