"""n-step replay: windows reduced to n-step transitions, checked against a plain loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bicl
from bicl.algos.base import HParams, TrainConfig
from bicl.algos.qmix import QMIXBaseline, QMIXBaselineConfig
from bicl.rl.replay import make_replay, nstep_transition
from bicl.rl.transition import Transition


def _transition(v=None, **fields) -> Transition:
    """A Transition with the given fields (``v``: a payload stored as ``extra``); the rest
    are zeros shaped like ``valid``."""
    zeros = jnp.zeros_like(fields["valid"], jnp.float32)
    full = {k: fields.get(k, zeros) for k in ("state", "x", "y", "reward", "next_state")}
    full.update(terminated=fields.get("terminated", fields["valid"] & False))
    return Transition(**full, valid=fields["valid"], ended=fields["ended"], extra=v)


def _plain_nstep(reward, valid, ended, terminated, gamma, cut=None):
    """One window by hand: walk forward until a step is invalid, the previous one ended, or
    (from the second step on) the step is cut."""
    g, m = 0.0, 0
    for k in range(len(reward)):
        if not valid[k] or (k > 0 and ended[k - 1]):
            break
        if k > 0 and cut is not None and cut[k]:
            break
        g += gamma**k * reward[k]
        m += 1
    last = max(m - 1, 0)
    return g, m, last, bool(terminated[last])


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 6),
    b=st.integers(1, 4),
    gamma=st.floats(0.5, 1.0),
    seed=st.integers(0, 2**31 - 1),
    with_cut=st.booleans(),
)
def test_nstep_transition_matches_plain_loop(n, b, gamma, seed, with_cut):
    """Also with a ``cut`` (exploratory steps ending a window before them, Watkins-style)."""
    rng = np.random.default_rng(seed)
    reward = rng.normal(size=(b, n)).astype(np.float32)
    valid = rng.random((b, n)) < 0.8
    ended = rng.random((b, n)) < 0.3
    terminated = ended & (rng.random((b, n)) < 0.5)
    cut = rng.random((b, n)) < 0.3 if with_cut else None
    seq = _transition(
        state=jnp.arange(b * n, dtype=jnp.float32).reshape(b, n),
        next_state={"pos": jnp.asarray(rng.normal(size=(b, n, 3)), jnp.float32)},
        reward=jnp.asarray(reward),
        valid=jnp.asarray(valid),
        ended=jnp.asarray(ended),
        terminated=jnp.asarray(terminated),
    )
    out = nstep_transition(seq, gamma, None if cut is None else jnp.asarray(cut))
    for i in range(b):
        row_cut = None if cut is None else cut[i]
        g, m, last, term = _plain_nstep(
            reward[i], valid[i], ended[i], terminated[i], gamma, row_cut
        )
        np.testing.assert_allclose(out.reward[i], g, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(out.discount[i], gamma**m, rtol=1e-5)
        want_next = seq.next_state["pos"][i, last]
        np.testing.assert_array_equal(out.next_state["pos"][i], want_next)
        assert bool(out.terminated[i]) == term
        assert float(out.state[i]) == i * n  # the first step's own fields
        assert bool(out.valid[i]) == bool(valid[i, 0])


def test_nstep_buffer_windows_stay_in_order_and_in_episode():
    """Through the flashbax buffer: 2 envs, episodes of 3 steps; every sampled window's return
    is the discounted sum of its own episode's remaining rewards (at most n of them)."""
    n, gamma, n_envs = 4, 0.9, 2
    buf = make_replay(1000, 8, 64, n_step=n, n_envs=n_envs, gamma=gamma)

    def tr(t, env_reward):
        return _transition(
            state=jnp.full((n_envs,), t, jnp.int32),
            reward=env_reward,
            next_state=jnp.full((n_envs,), t + 1, jnp.int32),
            valid=jnp.ones((n_envs,), bool),
            ended=jnp.full((n_envs,), t % 3 == 2),
            terminated=jnp.full((n_envs,), t % 3 == 2),
        )

    state = buf.init(jax.tree.map(lambda x: x[0], tr(0, jnp.zeros(n_envs))))
    for t in range(30):
        state = buf.add(state, tr(t, jnp.asarray([t, 100 + t], jnp.float32)))
    assert bool(buf.can_sample(state))
    batch = buf.sample(state, jax.random.PRNGKey(0)).experience
    for t0, g, nxt, disc in zip(
        np.asarray(batch.state),
        np.asarray(batch.reward),
        np.asarray(batch.next_state),
        np.asarray(batch.discount),
        strict=True,
    ):
        steps = range(t0, (t0 // 3) * 3 + 3)  # to the end of t0's episode
        base = g - sum(gamma ** (k - t0) * k for k in steps)
        offset = sum(gamma ** (k - t0) * 100 for k in steps)
        assert abs(base) < 1e-3 or abs(base - offset) < 1e-3  # env 0 or env 1
        assert nxt == steps[-1] + 1
        np.testing.assert_allclose(disc, gamma ** len(steps), rtol=1e-6)


def test_bad_n_step_is_a_value_error():
    with pytest.raises(ValueError, match="n_step"):
        make_replay(100, 1, 8, n_step=0)


def test_qmix_nstep_target_uses_the_buffer_discount():
    """QMIX's TD target is reward + discount * Q_target(next) with the n-step discount."""
    env = bicl.make("route/N3_M3")
    algo = QMIXBaseline(env, TrainConfig(batch_size=4, warmup=1))
    learner = algo.learner
    st_ = algo.init(jax.random.PRNGKey(1), HParams())
    s = env.reset(jax.random.PRNGKey(0))
    batch = jax.tree.map(lambda x: jnp.stack([x] * 4), algo._template(st_.learner))
    stacked = jax.tree.map(lambda x: jnp.stack([x] * 4), s)
    batch = batch.replace(
        state=stacked,
        next_state=stacked,
        valid=jnp.ones(4, bool),
        reward=jnp.asarray([0.0, 1.0, 2.0, 3.0]),
        discount=jnp.asarray([0.0, 0.5, 1.0, 0.25]),
    )
    q = learner.q_tot(st_.learner.params, s, batch.extra.options[0])
    qa = learner.greedy_options(st_.learner, s)
    q_next = learner.q_tot(st_.learner.target, s, qa)
    target = batch.reward + batch.discount * q_next
    want = float(jnp.mean((q - target) ** 2))
    _, info = learner.update(st_.learner, batch, jax.random.PRNGKey(2))
    np.testing.assert_allclose(float(info["td_loss"]), want, rtol=1e-5)


@settings(max_examples=20, deadline=None)
@given(
    n_step=st.sampled_from([1, 3]),
    active=st.lists(st.booleans(), min_size=1, max_size=12),
    seed=st.integers(0, 2**31 - 1),
)
def test_masked_add_is_a_no_op_when_inactive(n_step, active, seed):
    """A masked add with ``active = False`` leaves the buffer bit for bit as it was, so a
    sequence of masked adds equals the sequence of the active adds alone (the runs-vmapped
    loop relies on it); the buffer wraps around (capacity 8 transitions, 2 envs per add)."""
    buf = make_replay(8, 2, 4, n_step=n_step, n_envs=2, gamma=0.9)
    template = _transition(v=jnp.zeros(3), valid=jnp.zeros((), bool), ended=jnp.zeros((), bool))
    add = jax.jit(buf.add)
    rng = np.random.default_rng(seed)
    masked, plain = buf.init(template), buf.init(template)
    for on in active:
        batch = _transition(
            v=jnp.asarray(rng.normal(size=(2, 3)), jnp.float32),
            valid=jnp.ones(2, bool),
            ended=jnp.asarray(rng.random(2) < 0.3),
        )
        masked = add(masked, batch, jnp.asarray(on))
        if on:
            plain = buf.add(plain, batch)
    for a, b in zip(jax.tree.leaves(masked), jax.tree.leaves(plain), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("cut", [False, True])
def test_qmix_explore_record_and_window_cut(cut):
    """QMIX's record flags a step as explored exactly when some robot's option differs from
    its greedy one; with ``qmix.cut_at_exploration`` the buffer's windows are cut there."""
    from bicl.learners.qmix import QMIXConfig

    env = bicl.make("graph/dense_3_10/0")
    cfg = QMIXBaselineConfig(qmix=QMIXConfig(hidden=(16,), mixer_embed=8, cut_at_exploration=cut))
    algo = QMIXBaseline(env, TrainConfig(batch_size=4, warmup=1), cfg)
    learner = algo.learner
    qs = learner.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(0))
    greedy = np.asarray(learner.greedy_options(qs, s))
    flags = []
    mid = jnp.asarray(2100, jnp.int32)  # epsilon about 1/3: some steps greedy, some not
    for k in range(40):
        _, rec = learner.explore(qs, s, jax.random.PRNGKey(k), mid)
        differs = bool(np.any(np.asarray(rec.options) != greedy))
        assert bool(rec.explored) == differs
        flags.append(differs)
    assert any(flags) and not all(flags)  # both kinds occur
    late = jnp.asarray(10**6, jnp.int32)
    greedy_cfg = QMIXConfig(hidden=(16,), mixer_embed=8, eps_end=0.0)
    no_eps = QMIXBaseline(env, TrainConfig(), QMIXBaselineConfig(qmix=greedy_cfg)).learner
    _, rec = no_eps.explore(no_eps.init(jax.random.PRNGKey(0)), s, jax.random.PRNGKey(1), late)
    assert not bool(rec.explored)
    seq = jax.tree.map(lambda x: jnp.stack([x] * 3)[None], algo._template(qs))
    seq = seq.replace(extra=seq.extra.replace(explored=jnp.asarray([[False, True, False]])))
    got = algo.buffer.cut
    assert (got is not None) == cut
    if cut:
        np.testing.assert_array_equal(np.asarray(got(seq)), [[False, True, False]])
