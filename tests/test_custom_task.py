"""The documented user-written task works with the solver, the adapter and Bi-CL unchanged."""

from __future__ import annotations

import importlib.util
import itertools
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bicl
from bicl.tasks.protocol import shaping as protocol_shaping

_PATH = pathlib.Path(__file__).resolve().parents[1] / "examples" / "shield_corridor.py"


@pytest.fixture(scope="module")
def corridor():
    spec = importlib.util.spec_from_file_location("shield_corridor", _PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["shield_corridor"] = mod  # dataclasses resolve annotations via sys.modules
    spec.loader.exec_module(mod)
    return mod


def test_solver_matches_brute_force(corridor):
    env = corridor.make_corridor(n=3)
    rng = np.random.default_rng(0)
    for _ in range(25):
        cells = jnp.asarray(rng.integers(0, 8, size=3), jnp.int32)
        state = corridor.CorridorState(cell=cells, t=jnp.zeros((), jnp.int32))
        x = jnp.asarray(rng.integers(0, 2, size=3), jnp.int32)
        mask = np.asarray(env.guard_mask(state, x))
        best = max(
            float(env.utility(state, x, jnp.asarray(y)))
            for y in itertools.product(range(2), repeat=3)
            if all(mask[i, g] for i, g in enumerate(y))
        )
        y_star, value = bicl.solve_guards(env, state, x, return_value=True)
        assert float(value) == pytest.approx(best, abs=1e-6)
        assert np.all(mask[np.arange(3), np.asarray(y_star)])


def test_shield_halves_other_robots_hazard(corridor):
    env = corridor.make_corridor(n=2)
    state = corridor.CorridorState(cell=jnp.array([2, 2]), t=jnp.zeros((), jnp.int32))
    x = jnp.array([0, 1])  # robot 0 stays (may shield), robot 1 advances
    plain = float(env.utility(state, x, jnp.array([0, 0])))
    shielded = float(env.utility(state, x, jnp.array([1, 0])))
    hazard = float(env.hazard[2])
    assert plain == pytest.approx(-2 * hazard - 1.0)
    assert shielded == pytest.approx(-hazard - 0.5 * hazard - 1.0)
    # an advancing robot cannot shield: its guard is ignored
    assert float(env.utility(state, x, jnp.array([0, 1]))) == pytest.approx(plain)


def test_pettingzoo_api(corridor):
    from pettingzoo.test import parallel_api_test

    from bicl.adapters.pettingzoo import BiclParallelEnv

    parallel_api_test(BiclParallelEnv(corridor.make_corridor()), num_cycles=40)


def test_bicl_iteration_runs(corridor):
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL

    env = corridor.make_corridor()
    algo = BiCL(env, TrainConfig(n_envs=2, batch_size=8, buffer_size=64, warmup=8))
    st = algo.init(jax.random.PRNGKey(0), HParams(c=1.0))
    st, metrics = jax.jit(lambda s: algo.iteration(s, HParams(c=1.0), jax.random.PRNGKey(1)))(st)
    assert int(st.episode) == 2
    assert np.isfinite(float(metrics["imitation_loss"]))


def test_task_with_old_shaping_method_is_refused(corridor):
    """A task written for the old protocol (a ``shaping`` method) fails at class definition
    instead of training unshaped; one giving ``potential`` is accepted and its potential used."""
    base = corridor.ShieldCorridor
    with pytest.raises(TypeError, match="potential"):

        class OldTask(base):
            def shaping(self, state, next_state, gamma):
                return 0.0

    class NewTask(base):
        def potential(self, state):
            return -jnp.sum(self.goal - state.cell).astype(jnp.float32)

    ref = corridor.make_corridor(n=3)
    env = NewTask(hazard=ref.hazard, n=3, horizon=30)
    s = env.reset(jax.random.PRNGKey(0))
    s2 = env.transition(s, jnp.ones(3, jnp.int32))
    gamma = 0.5
    f = protocol_shaping(env, s, s2, jnp.asarray(False), gamma)
    phi = lambda st: -float(np.sum(ref.goal - np.asarray(st.cell)))  # noqa: E731
    np.testing.assert_allclose(float(f), gamma * phi(s2) - phi(s), rtol=1e-6)
    assert float(f) != 0.0
