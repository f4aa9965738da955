"""Observation models (fixed ring networks, explicit networks, sensing ranges) and the information
loss they cause (``bicl.analysis.observability``), checked against plain loops and a brute force."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bicl
from bicl.analysis.observability import imitation_bound
from bicl.analysis.optimum import known_optimum, params_digest
from bicl.cli import main
from bicl.errors import InvalidParamError
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.observation import ring_network
from bicl.tasks.route.env import RouteState, make_route


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 9).flatmap(lambda n: st.tuples(st.just(n), st.integers(0, n - 1))))
def test_ring_network_is_the_next_k_robots(nk):
    n, k = nk
    got = ring_network(n, k)
    want = np.zeros((n, n), bool)
    for i in range(n):
        for step in range(1, k + 1):
            want[i, (i + step) % n] = True
    np.testing.assert_array_equal(got, want)
    assert got.sum(axis=1).tolist() == [k] * n and not got.diagonal().any()


def test_paper_presets_observe_half_the_team_and_the_star_preset_one():
    for name, k in {"N3_M3": 1, "N4_M4": 2, "N5_M4": 2, "N5_M4*": 1}.items():
        graph = np.asarray(bicl.make(f"route/{name}").params.comm_graph)
        np.testing.assert_array_equal(graph, ring_network(graph.shape[0], k))
    for name in ("graph/dense_3_10/0", "graph/sparse_5_15/3"):
        env = bicl.make(name)
        np.testing.assert_array_equal(
            np.asarray(env.params.comm_graph), ring_network(env.n_robots, env.n_robots // 2)
        )
    # another team size keeps the neighbour count, capped at n - 1
    assert np.asarray(bicl.make("route/N5_M4", n_robots=2).params.comm_graph).sum() == 2
    assert np.asarray(bicl.make("route/N5_M4", n_robots=1).params.comm_graph).sum() == 0


def test_a_user_observation_model_replaces_the_presets_and_two_are_refused():
    env = bicl.make("route/N4_M4", sensing_radius=5.0)
    assert env.params.comm_graph is None and env.params.sensing_radius == 5.0
    env = bicl.make("graph/dense_3_10/0", sensing_hops=2)
    assert env.params.comm_graph is None and float(env.params.sensing_hops) == 2.0
    with pytest.raises(InvalidParamError, match="both choose whom a robot observes"):
        bicl.make("route/N4_M4", sensing_radius=5.0, comm_neighbours=1)
    with pytest.raises(InvalidParamError, match="comm_graph and comm_neighbours"):
        make_route(n_robots=2, comm_graph=[[0, 1], [1, 0]], comm_neighbours=1)
    with pytest.raises(InvalidParamError, match=r"comm_neighbours must be .*= 3\]"):
        bicl.make("route/N4_M4", comm_neighbours=4)


def test_cli_refuses_two_observation_models(tmp_path, capsys):
    argv = ["optimum", "route/N3_M3", "--set", "comm_neighbours=1", "--set", "sensing_radius=3"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "both choose whom a robot observes" in err[0]


def test_observation_is_left_out_of_the_optimum_key():
    star, full = bicl.make("route/N5_M4*"), bicl.make("route/N5_M4")
    assert params_digest(star) == params_digest(full)
    radius = bicl.make("route/N3_M3", sensing_radius=8.0)
    assert params_digest(radius) == params_digest(bicl.make("route/N3_M3"))
    assert known_optimum(radius) == known_optimum(bicl.make("route/N3_M3")) is not None
    zones = bicl.make("route/N3_M3", zone_features=False)
    assert known_optimum(zones) == known_optimum(bicl.make("route/N3_M3")) is not None
    # the dynamics still count
    assert params_digest(bicl.make("route/N3_M3", beta=0.5)) != params_digest(radius)
    hops = bicl.make("graph/dense_3_10/0", sensing_hops=1)
    assert known_optimum(hops) == known_optimum(bicl.make("graph/dense_3_10/0")) is not None


def test_graph_file_round_trip_keeps_one_observation_model(tmp_path):
    from bicl.tasks.graph import load_graph, save_graph

    env = bicl.make("graph/dense_3_10/0")
    path = tmp_path / "g.json"
    save_graph(env, path)
    again = load_graph(path)
    np.testing.assert_array_equal(np.asarray(again.params.comm_graph), env.params.comm_graph)


# ---------------------------------------------------------------------------------------------
# information loss

#: two robots on a short route with two overlapping zones: robot 0's best guard depends on
#: where robot 1 is
TINY = dict(n_robots=2, length=6.0, zones=[[1.0, 2.0, 4.0, 2.0], [2.0, 4.0, 5.0, 2.0]])


def test_full_observation_loses_nothing():
    env = make_route(**TINY, comm_neighbours=1)
    b = imitation_bound(env, episodes=4, draws=8)
    assert b.accuracy == 1.0 and b.regret == 0.0 and b.ambiguous == 0.0


def test_bound_matches_a_brute_force_over_the_unobserved_robot():
    """k = 0: robot 0 sees only itself. For every anchor the exact distribution of y*_0 over
    robot 1's lattice states and moves (enumerated) gives the best local accuracy; the Monte
    Carlo bound with many draws agrees with its mean."""
    env = make_route(**TINY, comm_neighbours=0)
    space = env.exact_space()
    b = imitation_bound(env, episodes=3, draws=2048, key=jax.random.PRNGKey(3))
    assert b.accuracy < 1.0 and b.regret > 0.0  # the check can fail

    # the anchors of the same call, rebuilt the same way: lattice random-team episodes
    from bicl.analysis.observability import _lattice_team

    k_team, _, _ = jax.random.split(jax.random.PRNGKey(3), 3)
    idx, slot = _lattice_team(env, space, k_team, 3)
    assert len(idx) == b.anchors
    vals = np.asarray(space.values, np.float32)
    exact = []
    for i0, s0 in zip(idx, slot, strict=True):
        x0 = space.move_cand[i0[0], s0[0]]
        counts = np.zeros(env.n_guards)
        for p1 in range(len(vals)):  # robot 1 anywhere, any valid move, uniformly
            ok = np.flatnonzero(space.move_ok[p1])
            for s1 in ok:
                state = RouteState(
                    pos=jnp.asarray([vals[i0[0]], vals[p1]]), t=jnp.asarray(0, jnp.int32)
                )
                x = jnp.asarray([x0, space.move_cand[p1, s1]], jnp.float32)
                counts[int(solve_guards(env, state, x)[0])] += 1.0 / len(ok)
        exact.append(counts.max() / counts.sum())
    # robot 0's share of the mean accuracy (robot 1's is symmetric in law, not in draws)
    assert b.per_robot[0] == pytest.approx(np.mean(exact), abs=0.03)


@pytest.mark.parametrize("model", [{"comm_neighbours": 0}, {"sensing_radius": 1.5}])
def test_fitted_eta_never_beats_the_bound(model):
    """Also under a radius, where completions that would be seen are dropped, so anchors keep
    different numbers of them (each anchor still weighs 1 on both sides)."""
    env = make_route(**TINY, **model)
    b = imitation_bound(env, episodes=2, draws=32, fit_steps=300)
    assert b.trained_accuracy is not None and 0.3 < b.trained_accuracy <= b.accuracy + 1e-6


def test_infoloss_cli_json_and_bad_input(capsys):
    argv = ["infoloss", "route/N3_M3", "--set", "comm_neighbours=0", "--no-optimum"]
    assert main([*argv, "--json", "--fit-steps", "0", "--episodes", "1", "--draws", "4"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["observed_teammates"] == 0.0 and 0.0 < out["accuracy"] <= 1.0
    assert out["trained_accuracy"] is None and out["with_optimum"] is False
    assert main([*argv, "--draws", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["bicl: error: --draws must be >= 1, got 0"]
