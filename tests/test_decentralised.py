"""Decentralised execution of Bi-CL: a robot's move and guard distribution depend only on what it
observes, and the two evaluation metrics execute what they claim (T-Reward: the imitation
policies' guards; RL-Reward: the optimiser's guards), checked against plain step-by-step loops.

One learner on route/N5_M4* observed by a sensing radius of 3 (the radius makes who observes
whom change with the positions) trained for a few iterations serves every test but the last;
the last checks the preset's own fixed network (its single compile is the file's main cost).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bicl
from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL
from bicl.rl.trainer import RunState, evaluate_run
from bicl.tasks.route.env import RouteState

ENV = "route/N5_M4s"  # alias of route/N5_M4*
RADIUS = {"sensing_radius": 3.0}  # replaces the preset's ring network
TRAIN = TrainConfig(
    n_envs=2, eval_episodes=3, batch_size=16, buffer_size=512, warmup=16, updates_per_step=1
)
#: a penalty that matters from the first episode (c_k = c / 2 at episode 0)
HP = HParams(c=10.0, h=0.0)


@pytest.fixture(scope="module")
def learner():
    """(algo, freshly initialised state, state after 4 iterations = 8 episodes)."""
    env = bicl.make(ENV, **RADIUS)
    algo = BiCL(env, TRAIN)
    fresh = jax.jit(algo.init)(jax.random.PRNGKey(0), HP)
    iteration = jax.jit(algo.iteration)
    st = fresh
    for k in range(4):
        st, _ = iteration(st, HP, jax.random.PRNGKey(10 + k))
    assert int(st.episode) == 8
    return algo, fresh, st


# ---------------------------------------------------------------------------------------------
# robot i's outputs do not depend on a robot it does not observe

#: two clusters more than the sensing radius (3) apart: robots 0-2 observe each other, as do
#: robots 3 and 4; no robot observes one of the other cluster. Every robot is inside a zone.
BASE_POS = (4.0, 5.5, 6.5, 16.0, 18.0)


def _perturbations(length):
    """(j, new position of robot j): small shifts both ways and a jump to the end (arrived)."""
    return [(j, p + d) for j, p in enumerate(BASE_POS) for d in (0.7, -0.7, 0.3)] + [
        (j, length) for j in range(len(BASE_POS))
    ]


@pytest.mark.parametrize("which", ["fresh", "trained"])
def test_robot_ignores_robots_it_does_not_observe(learner, which):
    """Robot j moved: every robot that observes j neither before nor after keeps its move,
    guard distribution and greedy guard (to 2 ulps: XLA CPU does not promise bitwise-equal
    recomputations, and a full-suite run once gave a 1-ulp difference), and the derivative of
    its move and guard probabilities with respect to robot j's position is exactly 0; every
    robot observing j before and after changes its guard distribution, with a nonzero
    derivative (so the check can fail)."""
    algo, fresh, trained = learner
    st = trained if which == "trained" else fresh
    env = algo.env

    def policy(pos):
        s = RouteState(pos=pos, t=jnp.asarray(5, jnp.int32))
        x, y = algo.decentralised_policy(st)(s, jax.random.PRNGKey(0))
        return x, algo.eta.probs(st.eta.params, s, x), y, env.neighbours(s)

    @jax.jit
    def outputs(pos):  # one state at a time: batching could change float rounding
        x, p, y, nb = policy(pos)
        jx, jp = jax.jacobian(lambda q: policy(q)[:2])(pos)  # [n, n], [n, Y, n]
        return x, p, y, nb, jx, jp

    base = np.asarray(BASE_POS, np.float32)
    x0, p0, y0, nb0, _, _ = jax.device_get(outputs(base))
    assert nb0[:3, :3].sum() == 6 and nb0[3:, 3:].sum() == 2 and not nb0[:3, 3:].any()
    assert np.all((p0 > 0).sum(axis=1) >= 2)  # every robot has a zone to guard
    blind_seen, seen_seen = set(), set()
    for j, new in _perturbations(float(env.params.length)):
        pos = base.copy()
        pos[j] = new
        x, p, y, nb, jx, jp = jax.device_get(outputs(pos))
        assert x[j] != x0[j]  # the perturbation reaches j's own network
        blind = ~nb0[:, j] & ~nb[:, j]
        blind[j] = False
        np.testing.assert_array_max_ulp(x[blind], x0[blind], maxulp=2)
        np.testing.assert_array_max_ulp(p[blind], p0[blind], maxulp=2)
        np.testing.assert_array_equal(y[blind], y0[blind])
        if new < env.params.length:  # a robot inside the route: j's position is differentiable
            assert np.all(jx[blind, j] == 0.0) and np.all(jp[blind][..., j] == 0.0)
        seen = nb0[:, j] & nb[:, j]
        assert np.all(np.any(p[seen] != p0[seen], axis=1)), (j, new)
        if new < env.params.length:  # (a saturated actor may keep its move: not asserted)
            assert np.all(np.any(jp[seen][..., j] != 0.0, axis=1)), (j, new)
        blind_seen.update(np.flatnonzero(blind).tolist())
        seen_seen.update(np.flatnonzero(seen).tolist())
    assert blind_seen == seen_seen == set(range(env.n_robots))  # every robot checked both ways


# ---------------------------------------------------------------------------------------------
# T-Reward and RL-Reward, re-done as plain loops


def _plain_actor(algo, st, s):
    """The actors on local observations, with the actor ``ddpg.eval_actor`` names (the online
    actor or one of its Polyak averages): ``u = clip((1 + m) tanh(pi^i(o^i)), -1, 1)``, then
    the stop band ``b_k = b min(k / E, 1)`` of the learner's episode ``k`` sends ``|u| <= b_k``
    to 0 and the rest linearly onto the whole range; ``x^i = v_max u'``."""
    cfg = algo.upper.cfg
    u = st.upper
    params = {"online": u.actor, "target": u.actor_target, "average": u.actor_average}
    raw = algo.upper.actor.apply(params[cfg.eval_actor], algo.env.observe(s))[:, 0]
    unit = jnp.clip((1.0 + cfg.velocity_margin) * jnp.tanh(raw), -1.0, 1.0)
    opened = (
        1.0 if cfg.stop_band_episodes == 0 else min(int(st.episode) / cfg.stop_band_episodes, 1.0)
    )
    b = cfg.stop_band * opened
    snapped = jnp.where(jnp.abs(unit) <= b, 0.0, jnp.sign(unit) * (jnp.abs(unit) - b) / (1.0 - b))
    return algo.env.params.v_max * snapped


def _plain_eta_logits(algo, st, s, x):
    """eta^i on (o^i, own move, moves of the robots i observes), infeasible guards masked."""
    env = algo.env
    f = jnp.clip(x, -env.params.v_max, env.params.v_max) / env.params.v_max  # [n]
    nb = env.neighbours(s)
    rows = [jnp.concatenate([f[i : i + 1], jnp.where(nb[i], f, 0.0)]) for i in range(env.n_robots)]
    inputs = jnp.concatenate([env.observe(s), jnp.stack(rows)], axis=1)
    raw = algo.eta.net.apply(st.eta.params, inputs)
    return jnp.where(env.guard_mask(s, x), raw, -1e9)


def _plain_returns(algo, st, hp, key):
    """(T-Reward, RL-Reward): Python loops over episodes and steps with ``bicl.step``, keys
    split as the library's evaluation splits them."""
    env, n = algo.env, algo.train.eval_episodes
    actor = jax.jit(lambda s: _plain_actor(algo, st, s))
    logits = jax.jit(lambda s, x: _plain_eta_logits(algo, st, s, x))
    c_k = bicl.penalty_schedule(st.episode, hp.c, hp.penalty_rate, hp.h)
    solve = jax.jit(lambda s, x, p: bicl.solve_guards(env, s, x, p, c_k))
    step = jax.jit(bicl.step)

    def t_guards(s, x):
        return jnp.argmax(logits(s, x), axis=-1)

    def rl_guards(s, x):
        return solve(s, x, jax.nn.softmax(logits(s, x), axis=-1))

    def mean_return(guards, k):
        total = 0.0
        for k_ep in jax.random.split(k, n):
            s = env.reset(jax.random.split(k_ep)[0])
            for _ in range(env.max_steps):
                x = actor(s)
                out = step(env, s, x, guards(s, x))
                total += float(out.reward)
                s = out.next_state
                if bool(out.terminated | out.truncated):
                    break
        return total / n

    k_t, k_rl = jax.random.split(key)
    return mean_return(t_guards, k_t), mean_return(rl_guards, k_rl)


def test_t_reward_runs_imitation_guards_and_rl_reward_the_optimiser(learner):
    """The library's T-Reward and RL-Reward (the trainer's evaluation) equal the returns of
    plain rollouts of the actors' moves with eta's greedy guards and with the optimiser's guards
    respectively, for a fresh and a trained learner."""
    algo, fresh, trained = learner
    # starts spread over [0, 20] (most robots inside a zone), so guards matter from step one
    env = bicl.make(ENV, start_spread=20.0, **RADIUS)
    spread = BiCL(env, TRAIN)
    lib = jax.jit(lambda st, k: evaluate_run(spread, RunState(algo=st, key=k), HP, k))
    key = jax.random.PRNGKey(7)
    plain = {}
    for which, st in (("fresh", fresh), ("trained", trained)):
        got = jax.device_get(lib(st, key))
        t, rl = _plain_returns(spread, st, HP, key)
        assert float(got["t_reward"]) == pytest.approx(t, rel=1e-5, abs=1e-4), which
        assert float(got["rl_reward"]) == pytest.approx(rl, rel=1e-5, abs=1e-4), which
        plain[which] = t, rl
    # the check can fail: an untrained eta disagrees with the optimiser, so the two rollouts
    # differ (by more than the tolerance above), and the optimiser's guards do better
    t, rl = plain["fresh"]
    assert rl > t + 1.0, plain


# ---------------------------------------------------------------------------------------------
# the preset's fixed ring network: robot i observes robot i + 1 (mod 5) only


def test_ring_network_robot_ignores_unobserved_teammates():
    """On route/N5_M4* as shipped, robot i's move depends on robots {i, i+1} (its observation)
    and its guard also on i+2 (through the move of i+1, which eta^i receives), so moving robot
    i+3 or i+4 leaves robot i's move, guard probabilities and guard bitwise unchanged; moving
    i+1 changes its guard probabilities (the check can fail). A plain loop over the network's
    rows gives the dependence sets."""
    env = bicl.make(ENV)
    net = np.asarray(env.params.comm_graph)
    assert net.sum(axis=1).tolist() == [1] * 5  # each robot observes one teammate
    algo = BiCL(env, TRAIN)
    st = jax.jit(algo.init)(jax.random.PRNGKey(1), HP)

    @jax.jit
    def outputs(pos):
        s = RouteState(pos=pos, t=jnp.asarray(5, jnp.int32))
        x, y = algo.decentralised_policy(st)(s, jax.random.PRNGKey(0))
        return x, algo.eta.probs(st.eta.params, s, x), y

    base = np.asarray(BASE_POS, np.float32)
    x0, p0, y0 = jax.device_get(outputs(base))
    for j in range(env.n_robots):
        pos = base.copy()
        pos[j] += 0.7
        x, p, y = jax.device_get(outputs(pos))
        for i in range(env.n_robots):
            observed = {i} | {int(k) for k in np.flatnonzero(net[i])}
            via_moves = observed | {int(m) for k in observed for m in np.flatnonzero(net[k])}
            if j not in via_moves:  # bitwise: robot i's inputs are bitwise the same
                assert x[i] == x0[i] and y[i] == y0[i], (i, j)
                np.testing.assert_array_equal(p[i], p0[i])
            elif j != i and j in observed:
                assert np.any(p[i] != p0[i]), (i, j)
