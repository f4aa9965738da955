"""PettingZoo adapter: API conformance and agreement with the protocol env."""

from __future__ import annotations

import warnings

import jax.numpy as jnp
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import bicl
from bicl.adapters.pettingzoo import parallel_env
from bicl.tasks.graph import CONFIGS, DENSITIES
from bicl.tasks.protocol import step
from bicl.tasks.route.env import ROUTE_PRESETS

#: every built-in task: each route preset and one frozen graph of each configuration
BUILTIN = [f"route/{k}" for k in ROUTE_PRESETS] + [
    f"graph/{d}_{r}_{v}/0" for d in DENSITIES for r, v in CONFIGS
]


@pytest.mark.parametrize("name", BUILTIN)
def test_parallel_api_every_builtin_task(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the API test reports soft problems as warnings
        parallel_api_test(parallel_env(name), num_cycles=60)


@pytest.mark.parametrize("name", ["route/N3_M3", "route/N5_M4*", "graph/dense_3_10/0"])
def test_info_mask_samples_feasible_actions(name):
    """``action_space.sample(mask=info["action_mask"])`` (what PettingZoo tools do) gives
    actions the adapter accepts, with guards feasible under the mask."""
    penv = parallel_env(name)
    obs, infos = penv.reset(seed=3)
    for _ in range(40):
        actions = {}
        for agent in penv.agents:
            mask = infos[agent]["action_mask"]
            space = penv.action_space(agent)
            assert mask.keys() == space.spaces.keys()
            act = space.sample(mask=mask)
            assert space.contains(act)
            assert mask["guard"][act["guard"]] == 1
            if mask["move"] is not None:
                assert mask["move"][act["move"]] == 1
            actions[agent] = act
        obs, _, term, trunc, infos = penv.step(actions)
        if not penv.agents:
            obs, infos = penv.reset()


def _act(v, g):
    return {"move": np.asarray([v], np.float32), "guard": g}


def test_route_episode_matches_protocol():
    """Team reward to every agent, equal to bicl.step's; episode ends for all at arrival."""
    penv = parallel_env("route/N3_M3")
    env = penv.env
    obs, infos = penv.reset(seed=0)
    assert set(obs) == set(penv.possible_agents) == {"robot_0", "robot_1", "robot_2"}
    assert obs["robot_0"].shape == (env.obs_dim,) and obs["robot_0"].dtype == np.float32
    state = penv._state  # the adapter's own start state; stepped in parallel below
    steps = 0
    while penv.agents:
        # robot 0 slow and guarding its first zone when feasible, the others fast
        mask = infos["robot_0"]["action_mask"]["guard"]
        g0 = int(np.flatnonzero(mask)[-1])
        actions = {"robot_0": _act(1.0, g0), "robot_1": _act(3.0, 0), "robot_2": _act(3.0, 0)}
        obs, rew, term, trunc, infos = penv.step(actions)
        out = step(env, state, jnp.asarray([1.0, 3.0, 3.0]), jnp.asarray([g0, 0, 0]))
        state = out.next_state
        assert len(set(rew.values())) == 1
        assert rew["robot_0"] == pytest.approx(float(out.reward), rel=1e-6)
        assert len(set(term.values())) == 1 and len(set(trunc.values())) == 1
        steps += 1
    assert steps == 30  # robot 0 needs 30 steps at speed 1
    assert term["robot_0"] and not trunc["robot_0"]
    assert penv.agents == []


def test_infeasible_guard_counts_as_none():
    penv = parallel_env("route/N3_M3")
    penv.reset(seed=1)  # everyone at 0: outside every zone
    _, rew, _, _, infos = penv.step({a: _act(0.0, 2) for a in penv.agents})
    assert all(i["guard_used"] == 0 for i in infos.values())
    penv.reset(seed=1)
    _, rew_none, _, _, _ = penv.step({a: _act(0.0, 0) for a in penv.agents})
    assert rew == rew_none


def test_seeded_reset_is_reproducible_and_missing_action_raises():
    penv = parallel_env("route/N3_M3", start_spread=5.0)
    a, _ = penv.reset(seed=7)
    b, _ = penv.reset(seed=7)
    np.testing.assert_array_equal(a["robot_1"], b["robot_1"])
    with pytest.raises(ValueError, match="no action"):
        penv.step({"robot_0": _act(1.0, 0)})


def test_graph_masks_and_invalid_move():
    name = next(n for n in bicl.list_envs() if n.startswith("graph/"))
    penv = parallel_env(name)
    obs, infos = penv.reset(seed=0)
    o = obs["robot_0"]
    assert set(o) == {"observation", "action_mask"}
    move_mask = o["action_mask"]["move"]
    assert move_mask.dtype == np.int8 and move_mask.any()
    by_move = infos["robot_0"]["guard_mask_by_move"]
    assert by_move.shape == (penv.env.move_space.n, penv.env.n_guards)
    assert np.all(by_move[move_mask.astype(bool), 0] == 1)  # "no guard" always feasible
    bad = int(np.flatnonzero(move_mask == 0)[0]) if (move_mask == 0).any() else None
    if bad is not None:
        actions = {a: {"move": int(np.flatnonzero(move_mask)[0]), "guard": 0} for a in penv.agents}
        actions["robot_0"] = {"move": bad, "guard": 0}
        with pytest.raises(ValueError, match="not valid"):
            penv.step(actions)
