"""The generic tools on the graph task: PettingZoo adapter, reference teams, ``bicl reference``.

Each is checked against the independent plain-Python graph reference (``graph_reference.py``),
not only for running.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from graph_reference import RefGraph, naive_return  # tests/ is on sys.path
from pettingzoo.test import parallel_api_test

import bicl
from bicl.adapters.pettingzoo import parallel_env
from bicl.analysis.reference import naive_team_return, random_team_return, reference
from bicl.cli import main
from bicl.tasks.graph import frozen_text, make_graph

GRAPHS = ["sparse_3_5/4", "sparse_5_15/2", "dense_3_10/1", "dense_5_15/0"]


def spec_of(name: str) -> dict:
    """A frozen graph's description with the network its registered name observes through
    (`docs/graph.md`: half the team, rounded down)."""
    spec = json.loads(frozen_text(name))
    return {**spec, "comm_neighbours": spec["n_robots"] // 2}


# --------------------------------------------------------------------------------------------
# PettingZoo adapter


@pytest.mark.parametrize("name", ["sparse_5_10/3", "dense_5_15/0"])
def test_parallel_api_test_on_graphs(name):
    parallel_api_test(parallel_env(f"graph/{name}"), num_cycles=40)


@pytest.mark.parametrize("k, name", list(enumerate(GRAPHS)))
def test_adapter_episode_matches_reference(k, name):
    ref = RefGraph(spec_of(name))
    penv = parallel_env(f"graph/{name}")
    rng = np.random.default_rng(k)
    obs, infos = penv.reset(seed=k)
    nodes = [ref.start] * ref.n
    steps = 0
    while penv.agents:
        want_obs = ref.observe(nodes)
        xs, ys = [], []
        for i, agent in enumerate(penv.possible_agents):
            valid = ref.valid_moves(nodes[i])
            mask = obs[agent]["action_mask"]["move"]
            assert mask.tolist() == [int(v in valid) for v in range(ref.V)]
            np.testing.assert_array_equal(obs[agent]["observation"], want_obs[i])
            by_move = infos[agent]["guard_mask_by_move"]
            want = [[int(m in valid and ref.feasible(m, g)) for g in range(ref.E + 1)]
                    for m in range(ref.V)]  # fmt: skip
            assert by_move.tolist() == want
            # half the time along a cheapest path (so episodes finish), else any valid move
            x = ref.toward(nodes[i]) if rng.random() < 0.5 else int(rng.choice(sorted(valid)))
            options = np.flatnonzero(by_move[x])
            g = int(rng.choice(options)) if rng.random() < 0.8 else int(rng.integers(ref.E + 1))
            xs.append(x)
            ys.append(g)
        actions = {a: {"move": xs[i], "guard": ys[i]} for i, a in enumerate(penv.agents)}
        obs, rewards, terms, truncs, infos = penv.step(actions)
        used = [g if ref.feasible(x, g) else 0 for x, g in zip(xs, ys, strict=True)]
        new = [ref.new_node(s, x) for s, x in zip(nodes, xs, strict=True)]
        arrived = all(s == ref.goal for s in new)
        want_r = ref.utility(nodes, xs, ys) + (ref.bonus if arrived else 0.0)
        for i, agent in enumerate(penv.possible_agents):
            assert rewards[agent] == pytest.approx(want_r, rel=1e-6, abs=1e-5)
            assert infos[agent]["guard_used"] == used[i]
            assert terms[agent] == arrived
            assert truncs[agent] == (steps + 1 >= ref.max_steps and not arrived)
        nodes, steps = new, steps + 1
    assert steps <= ref.max_steps


def test_adapter_refuses_invalid_graph_move():
    name = "sparse_3_10/7"
    ref = RefGraph(spec_of(name))
    penv = parallel_env(f"graph/{name}")
    penv.reset(seed=0)
    far = next(v for v in range(ref.V) if v not in ref.valid_moves(ref.start))
    actions = {a: {"move": ref.start, "guard": 0} for a in penv.agents}
    actions["robot_1"] = {"move": far, "guard": 0}
    with pytest.raises(ValueError, match="not valid"):
        penv.step(actions)


# --------------------------------------------------------------------------------------------
# reference teams


def test_naive_team_on_hand_computed_graph():
    # 0 -4- 1 -6- 2; node 1 guards edge 0, node 2 guards edge 1. Both robots cross together and
    # (greedily) guard each other: step 1 -(2 + 2) - 1, step 2 -(3 + 3) - 1, then the bonus 10.
    env = make_graph(
        n_robots=2,
        n_nodes=3,
        edges=[[0, 1], [1, 2]],
        edge_cost=[4, 6],
        guardable=[[1, 0], [2, 1]],
        start=0,
        goal=2,
    )
    value, option = naive_team_return(env, jax.random.PRNGKey(0))
    assert option == 0
    assert value == pytest.approx(-5 - 7 + 10)


@pytest.mark.parametrize("name", GRAPHS)
def test_reference_teams_on_frozen_graphs(name):
    env = bicl.make(f"graph/{name}")
    ref = RefGraph(spec_of(name))
    value, _ = naive_team_return(env, jax.random.PRNGKey(0))
    assert value == pytest.approx(naive_return(ref), rel=1e-5, abs=1e-4)
    rand = random_team_return(env, jax.random.PRNGKey(1), episodes=16)
    # every step costs at most n * (largest edge) + delta; the bonus is paid at most once
    floor = -ref.max_steps * (ref.n * max(ref.cost) + ref.delta)
    assert floor <= rand < value


def test_bicl_reference_cli_on_graph(capsys, tmp_path):
    assert main(["reference", "graph/sparse_3_5/0", "--json", "--episodes", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    want = reference(bicl.make("graph/sparse_3_5/0"), jax.random.PRNGKey(0), 4)
    assert out["naive"] == pytest.approx(want["naive"])
    assert out["random"] == pytest.approx(want["random"])
    spec = dict(spec_of("sparse_3_5/0"))
    spec["edges"] = [[0, 0]] + spec["edges"][1:]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(spec))
    assert main(["reference", "graph", "--set", f"path={bad}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "edge 0 is a self-loop at node 0" in err
    assert main(["reference", "graph/dense_5_15/15"]) == 2
    assert "unknown graph" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# benchmarks


def test_bench_solver_on_graph_agrees_with_plain_enumeration():
    from bicl.bench.solver import bench_solver

    r = bench_solver(bicl.make("graph/sparse_3_10/7"), batch=64, reps=1)
    assert r["solves_per_s"] > 0 and r["reference_solves_per_s"] > 0
    assert r["max_abs_value_diff"] < 1e-4
