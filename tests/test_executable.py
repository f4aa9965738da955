"""Best executable plan: against an exhaustive search over memoryless policies, full observation,
monotonicity in what the robots observe, and the plan itself (replayed, executable)."""

from __future__ import annotations

import functools
import itertools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import bicl
from bicl.analysis.compare import executability
from bicl.analysis.executable import best_executable
from bicl.analysis.optimum import exact_optimum
from bicl.cli import main
from bicl.errors import InvalidParamError
from bicl.rl.features import guard_inputs
from bicl.tasks.graph import make_graph

# 4 nodes, start 0, goal 3: a short risky edge 1-3 that node 2 can guard, a detour 0-2-3 that
# node 1 can guard; one guardable edge per node, so a guard is "that edge or none"
SMALL = dict(
    n_nodes=4,
    edges=[[0, 1], [1, 3], [0, 2], [2, 3], [1, 2]],
    edge_cost=[1, 6, 1, 4, 1],
    guardable=[[2, 1], [1, 3]],
    start=0,
    goal=3,
    n_robots=2,
    alpha_star=0.2,
    max_steps=5,
    goal_bonus=10.0,
)


def policies_brute_force(env) -> float:
    """Best return over every pair of memoryless policies of robots that observe nobody.

    Robot ``i`` sees only its own node, so its policy is a map ``pi_i: node -> next node`` and
    its guard input (own node and own move) is its node too: a guard map ``g_i: node ->
    {none, the edge its new node can guard}``. Enumerate every pair of both (guard maps over
    the nodes a robot acts at), play them through ``bicl.step`` (memoised per joint state,
    moves and guards) and keep the best return.
    """
    p = env.params
    n_nodes, goal = env.n_nodes, int(p.goal)
    adj = np.asarray(p.adjacency)
    guardable = np.asarray(p.guardable)  # [V, E]
    options = [
        [goal] if v == goal else [v, *np.flatnonzero(adj[v]).tolist()] for v in range(n_nodes)
    ]
    maps = list(itertools.product(*options))  # pi(v) for every node
    stepper = jax.jit(lambda s, x, y: bicl.step(env, s, x, y))
    s0 = env.reset(jax.random.PRNGKey(0))

    @functools.cache
    def outcome(nodes, t, x, y):
        s = s0.replace(node=jnp.asarray(nodes, jnp.int32), t=jnp.asarray(t, jnp.int32))
        out = stepper(s, jnp.asarray(x, jnp.int32), jnp.asarray(y, jnp.int32))
        return (
            float(out.reward),
            tuple(np.asarray(out.next_state.node).tolist()),
            bool(out.terminated),
        )

    def play(pis, guards):
        nodes, total, path = (int(p.start),) * env.n_robots, 0.0, []
        for t in range(env.max_steps):
            path.append(nodes)
            x = tuple(pis[i][v] for i, v in enumerate(nodes))
            y = tuple(guards[i].get(v, 0) for i, v in enumerate(nodes))
            r, nodes, done = outcome(nodes, t, x, y)
            total += r
            if done:
                break
        return total, (*path, nodes)

    best, seen = -np.inf, set()
    for pis in itertools.product(maps, repeat=env.n_robots):
        # guards move no one, so the path follows from the policies alone; policies that
        # differ only at nodes never acted at play the same path with the same guard choices
        _, path = play(pis, [{}] * env.n_robots)
        if path in seen:
            continue
        seen.add(path)
        # per robot and node it acts at: none, or the edge guardable from pi(v)
        per_robot = []
        for i, pi in enumerate(pis):
            at = sorted({w[i] for w in path[:-1]})
            choices = [[0, *(1 + np.flatnonzero(guardable[pi[v]])).tolist()] for v in at]
            per_robot.append([dict(zip(at, c, strict=True)) for c in itertools.product(*choices)])
        for guards in itertools.product(*per_robot):
            best = max(best, play(pis, guards)[0])
    return best


def plan_is_executable(env, res) -> bool:
    s = env.reset(jax.random.PRNGKey(0))
    obs, gin = [], []
    for x, y in zip(res.moves, res.guards, strict=True):
        obs.append(np.asarray(env.observe(s)))
        gin.append(np.asarray(guard_inputs(env, s, jnp.asarray(x))))
        s = bicl.step(env, s, jnp.asarray(x), jnp.asarray(y)).next_state
    return executability(np.stack(obs), res.moves, res.guards, guard_obs=np.stack(gin)).executable


def test_equals_brute_force_over_policies():
    env = make_graph(**SMALL, comm_neighbours=0)
    res = best_executable(env)
    assert res.exact
    assert res.team_return == pytest.approx(policies_brute_force(env), abs=1e-4)
    # the instance is one where observing nobody costs something
    assert res.team_return < exact_optimum(env).team_return - 1e-3
    assert res.upper_bound == res.team_return
    assert plan_is_executable(env, res)


def test_plan_replays_and_is_executable_on_a_frozen_graph(capsys):
    # the presets' ring; on graph 6 the guards' commitments bind (a search that forgets them
    # returns a plan that replays 6.5 lower), docs/quality.md has -14.00
    env = bicl.make("graph/dense_3_10/6")
    res = best_executable(env)
    assert res.exact and res.team_return <= res.optimum + 1e-6
    assert res.team_return == pytest.approx(-14.0, abs=1e-4)
    assert res.rewards.sum() == pytest.approx(res.team_return, abs=1e-4)
    assert plan_is_executable(env, res)
    # the CLI reports the search; graph 1's value as in docs/quality.md
    assert main(["optimum", "graph/dense_3_10/1", "--executable", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    exe = got["executable"]
    assert exe["exact"] and exe["team_return"] == pytest.approx(-18.25, abs=1e-4)
    assert exe["observation_cost"] == pytest.approx(got["team_return"] - exe["team_return"])
    assert exe["optimum"] == got["team_return"] and len(exe["moves"]) == exe["steps"]


@pytest.mark.parametrize(
    "argv", [["--max-nodes", "5"], ["--executable", "--max-nodes", "0"]], ids=["alone", "zero"]
)
def test_cli_refuses_a_bad_node_budget(capsys, argv):
    assert main(["optimum", "graph/dense_3_10/1", *argv]) == 2
    err = capsys.readouterr().err
    assert "--max-nodes" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cost=st.lists(st.integers(1, 6), min_size=5, max_size=5), alpha=st.sampled_from([0.2, 0.5]))
def test_more_observed_teammates_never_lower_it(cost, alpha):
    spec = {**SMALL, "n_robots": 3, "edge_cost": cost, "alpha_star": alpha}
    values = [best_executable(make_graph(**spec, comm_neighbours=k)) for k in range(3)]
    assert all(v.exact for v in values)
    got = [v.team_return for v in values]
    assert got[0] <= got[1] + 1e-5 and got[1] <= got[2] + 1e-5
    # observing everyone: the optimum never repeats a joint state, so its plan is executable
    assert got[2] == pytest.approx(values[2].optimum, abs=1e-4)


def test_node_budget_gives_an_interval():
    env = make_graph(**SMALL, comm_neighbours=0)
    full = best_executable(env)
    cut = best_executable(env, max_nodes=2)
    assert cut.nodes >= 2
    assert cut.team_return <= full.team_return + 1e-6 <= cut.upper_bound + 2e-6
    assert cut.upper_bound <= cut.optimum + 1e-6
    with pytest.raises(InvalidParamError, match="max_nodes"):
        best_executable(env, max_nodes=0)
