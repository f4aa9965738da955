"""The shared actor-critic learner: TD3's twin-critic target and delayed actor, and the
exploration mixture, each against a direct computation."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from jax.flatten_util import ravel_pytree

import bicl
from bicl.learners.ddpg import DDPG, DDPGConfig, VelocityCodec, hold_plan
from bicl.rl.transition import Transition
from bicl.tasks.route.env import RouteState


def _learner(**cfg):
    env = bicl.make("route/N3_M3")
    return env, DDPG(env, VelocityCodec(env), DDPGConfig(**cfg), gamma=0.9)


def _batch(env, key, n=64):
    ks = jax.random.split(key, 5)
    pos = jax.random.uniform(ks[0], (n, env.n_robots)) * env.params.length
    nxt = jnp.clip(pos + jax.random.uniform(ks[1], (n, env.n_robots)) * 3.0, 0, env.params.length)
    t = jnp.zeros((n,), jnp.int32)
    zeros = jnp.zeros((n, env.n_robots))
    return Transition(
        state=RouteState(pos=pos, t=t),
        x=zeros,
        y=zeros.astype(jnp.int32),
        reward=jax.random.normal(ks[3], (n,)),
        next_state=RouteState(pos=nxt, t=t + 1),
        terminated=jax.random.uniform(ks[4], (n,)) < 0.2,
        valid=jnp.ones((n,), bool),
        ended=jnp.zeros((n,), bool),
        extra=jax.random.uniform(ks[2], (n, env.n_robots, 1), minval=-1.0, maxval=1.0),
    )


def test_twin_critic_target_is_the_minimum_of_both_target_critics():
    env, ddpg = _learner(twin_critic=True, policy_delay=1)
    st = ddpg.init(jax.random.PRNGKey(0))
    batch = _batch(env, jax.random.PRNGKey(1))
    # the two critics start from independent initialisations
    q = jax.vmap(lambda s, f: ddpg.qs(st.critic, s, f))(batch.state, batch.extra)
    assert q.shape == (64, 2) and not np.allclose(q[:, 0], q[:, 1])

    # the loss the update reports is the squared error to r + gamma (1 - d) min_j Q'_j(s', pi'(s'))
    _, losses = ddpg.update(st, batch, jax.random.PRNGKey(2))
    q_next = []
    for i in range(64):
        s_next = jax.tree.map(lambda a, i=i: a[i], batch.next_state)
        f = jnp.tanh(ddpg.raw(st.actor_target, s_next))
        q_next.append(min(float(v) for v in ddpg.qs(st.critic_target, s_next, f)))
    target = np.asarray(batch.reward) + 0.9 * (
        1 - np.asarray(batch.terminated, np.float32)
    ) * np.asarray(q_next)
    expected = np.mean(np.sum((np.asarray(q) - target[:, None]) ** 2, axis=1))
    assert float(losses["critic_loss"]) == pytest.approx(expected, rel=1e-4)


def test_actor_and_targets_move_every_policy_delay_updates():
    env, ddpg = _learner(policy_delay=3)
    st = ddpg.init(jax.random.PRNGKey(0))
    batch = _batch(env, jax.random.PRNGKey(1))
    update = jax.jit(ddpg.update)

    def same(a, b):
        pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
        return all(np.array_equal(x, y) for x, y in pairs)

    for k in range(7):
        new, _ = update(st, batch, jax.random.PRNGKey(10 + k))
        assert not same(new.critic, st.critic)  # the critics learn every update
        moved = k % 3 == 0
        assert same(new.actor, st.actor) != moved, k
        assert same(new.actor_target, st.actor_target) != moved, k
        assert same(new.critic_target, st.critic_target) != moved, k
        st = new
    assert int(st.updates) == 7


def test_static_phase_equals_the_run_time_delay():
    """Updates told their phase (skipping the discarded actor work) give the same states as
    updates that decide from the counter at run time."""
    env, ddpg = _learner(policy_delay=2)
    st_dyn = st_static = ddpg.init(jax.random.PRNGKey(0))
    update = jax.jit(ddpg.update, static_argnums=3)
    for k in range(6):
        batch = _batch(env, jax.random.PRNGKey(100 + k))
        key = jax.random.PRNGKey(10 + k)
        st_dyn, l_dyn = update(st_dyn, batch, key, None)
        st_static, l_static = update(st_static, batch, key, k % 2)
        for a, b in zip(jax.tree.leaves(st_dyn), jax.tree.leaves(st_static), strict=True):
            # equal up to float rounding (XLA fuses the two programs differently)
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
        assert float(l_static["critic_loss"]) == pytest.approx(float(l_dyn["critic_loss"]))
        if k % 2 == 0:  # actor steps report policy_delay x the actor loss, the others 0
            want = 2 * float(l_dyn["actor_loss"])
            assert float(l_static["actor_loss"]) == pytest.approx(want, rel=1e-5)
        else:
            assert float(l_static["actor_loss"]) == 0.0


def test_exploration_mixes_gaussian_noise_and_uniform_draws():
    env, _ = _learner()
    codec = VelocityCodec(env)
    raw = jnp.full((env.n_robots, 1), -4.0)  # a saturated actor: tanh(-4) = -0.9993
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)

    def draw(noise, uniform):
        (x, _), u = jax.vmap(lambda k: codec.explore(env, None, raw, k, noise, uniform))(keys)
        np.testing.assert_allclose(np.asarray(x), 3.0 * np.asarray(u[..., 0]), rtol=1e-6)
        return np.asarray(u).ravel()

    # no uniform draws: clip(tanh(raw) + noise N(0, 1)) never reaches the far side
    u = draw(0.1, 0.0)
    assert u.max() < 0.0 and u.min() >= -1.0
    # only uniform draws: uniform on [-1, 1] (mean 0, half positive, variance 1/3)
    u = draw(0.1, 1.0)
    assert abs(u.mean()) < 0.03 and abs((u > 0).mean() - 0.5) < 0.03
    assert u.var() == pytest.approx(1 / 3, abs=0.02)
    # a mixture: the positive share is half the uniform probability
    u = draw(0.1, 0.2)
    assert (u > 0).mean() == pytest.approx(0.1, abs=0.015)


@pytest.mark.parametrize("twin", [True, False])
def test_actor_value_is_the_first_critic(twin):
    """``q`` (what the actors ascend) is the first critic of ``qs``, computed from its own
    parameters only; its gradient never reaches the second critic."""
    env, ddpg = _learner(twin_critic=twin)
    st = ddpg.init(jax.random.PRNGKey(0))
    batch = _batch(env, jax.random.PRNGKey(1), n=8)
    for i in range(8):
        s = jax.tree.map(lambda a, i=i: a[i], batch.state)
        f = batch.extra[i]
        np.testing.assert_allclose(ddpg.q(st.critic, s, f), ddpg.qs(st.critic, s, f)[0], rtol=1e-6)
    if twin:
        s = jax.tree.map(lambda a: a[0], batch.state)
        grad = jax.grad(lambda cp: ddpg.q(cp, s, batch.extra[0]))(st.critic)
        assert all(float(jnp.abs(g[1]).max()) == 0.0 for g in jax.tree.leaves(grad))
        assert any(float(jnp.abs(g[0]).max()) > 0.0 for g in jax.tree.leaves(grad))


def test_target_smoothing_adds_clipped_noise_to_the_target_velocities():
    env, ddpg = _learner(twin_critic=True, policy_delay=1, target_noise=0.3, target_noise_clip=0.1)
    feats = jnp.array([[[0.95], [-0.2], [0.0]]] * 200)  # [B, n, 1]
    out = np.asarray(ddpg._smooth(feats, jax.random.PRNGKey(3)))
    eps = out - np.asarray(feats)
    # noise within +-clip, the result within the velocity range, and the clip reached
    # (std 0.3 against a clip of 0.1: most draws are clipped)
    assert np.all(np.abs(eps) <= 0.1 + 1e-6) and np.all(np.abs(out) <= 1.0)
    assert np.isclose(np.abs(eps[:, 1:]), 0.1).mean() > 0.5
    assert np.all(out[:, 0] <= 1.0) and np.any(np.isclose(out[:, 0], 1.0))

    # the TD target uses the smoothed features: the reported loss moves, and off is unchanged
    st = ddpg.init(jax.random.PRNGKey(0))
    batch = _batch(env, jax.random.PRNGKey(1))
    _, smoothed = ddpg.update(st, batch, jax.random.PRNGKey(2))
    _, plain_ddpg = _learner(twin_critic=True, policy_delay=1)
    _, plain = plain_ddpg.update(st, batch, jax.random.PRNGKey(2))
    assert float(smoothed["critic_loss"]) != float(plain["critic_loss"])
    _, zero_ddpg = _learner(twin_critic=True, policy_delay=1, target_noise=0.0)
    _, zero = zero_ddpg.update(st, batch, jax.random.PRNGKey(2))
    assert float(zero["critic_loss"]) == float(plain["critic_loss"])


@given(raw=st.floats(-6.0, 6.0, allow_nan=False), margin=st.sampled_from([0.0, 0.05, 0.1, 0.5]))
def test_velocity_margin_map_matches_its_closed_form(raw, margin):
    env, _ = _learner()
    codec = VelocityCodec(env, margin)
    r = jnp.full((env.n_robots, 1), raw, jnp.float32)
    x, _ = codec.greedy(env, None, r)
    want = 3.0 * min(1.0, max(-1.0, (1.0 + margin) * math.tanh(raw)))
    np.testing.assert_allclose(np.asarray(x), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(codec.features(env, None, r, None))[:, 0] * 3.0, x)
    # the top speed is reached at a finite pre-activation only with a positive margin
    if margin > 0:
        at = math.atanh(1.0 / (1.0 + margin)) + 0.01
        assert float(codec.greedy(env, None, jnp.full_like(r, at))[0][0]) == 3.0
    else:
        assert float(codec.greedy(env, None, jnp.full_like(r, 4.0))[0][0]) < 3.0


def test_velocity_margin_rejects_negative_values():
    env, _ = _learner()
    with pytest.raises(ValueError, match="margin"):
        VelocityCodec(env, -0.1)


def _snap(u, b):
    """The stop band's map on one unit velocity, written out."""
    if abs(u) <= b:
        return 0.0
    return math.copysign((abs(u) - b) / (1.0 - b), u)


@given(
    raw=st.floats(-6.0, 6.0, allow_nan=False),
    margin=st.sampled_from([0.0, 0.1]),
    band=st.sampled_from([0.0, 0.05, 0.2, 0.5]),
)
def test_stop_band_map_matches_its_closed_form(raw, margin, band):
    env, _ = _learner()
    codec = VelocityCodec(env, margin, band)
    r = jnp.full((env.n_robots, 1), raw, jnp.float32)
    x, _ = codec.greedy(env, None, r)
    u = min(1.0, max(-1.0, (1.0 + margin) * math.tanh(raw)))
    np.testing.assert_allclose(np.asarray(x), 3.0 * _snap(u, band), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(codec.features(env, None, r, None))[:, 0] * 3.0, x)
    if band > 0 and abs(u) < band - 1e-4:
        assert np.all(np.asarray(x) == 0.0)  # an exact stop, not a small speed
    # the gradient passes straight through the band (and the snap's slope outside it)
    grad = jax.grad(lambda q: codec.features(env, None, q, None).sum())(r)
    t = math.tanh(raw)
    want = 0.0 if abs((1.0 + margin) * t) > 1.0 else (1.0 + margin) * (1 - t * t) / (1 - band)
    np.testing.assert_allclose(np.asarray(grad)[:, 0], want, rtol=1e-4, atol=1e-6)


def test_stop_band_in_exploration_and_holds():
    env, _ = _learner()
    n = 4096
    codec = VelocityCodec(env, 0.0, 0.2)
    raw = jnp.zeros((n, 1))
    # uniform draws over the whole range stop exactly with the band's share of the range
    (x, _), u = codec.explore(env, None, raw, jax.random.PRNGKey(0), 0.0, 1.0)
    np.testing.assert_array_equal(np.asarray(x), 3.0 * np.asarray(u)[:, 0])
    assert abs(float(jnp.mean(x == 0.0)) - 0.2) < 0.03
    assert float(jnp.max(x)) > 2.9 and float(jnp.min(x)) < -2.9  # the whole range stays
    # Gaussian noise inside the band is an exact stop; without the band it never is
    (x, _), _ = codec.explore(env, None, raw, jax.random.PRNGKey(1), 0.05, 0.0)
    (x0, _), _ = VelocityCodec(env).explore(env, None, raw, jax.random.PRNGKey(1), 0.05, 0.0)
    assert float(jnp.mean(x == 0.0)) > 0.99 and float(jnp.mean(x0 == 0.0)) < 0.01
    # a held velocity goes through the same snap
    feats = jnp.full((3, 1), 0.5)
    held = jnp.array([True, True, False])
    (xh, _), uh = codec.hold((feats[:, 0] * 3.0, None), feats, held, jnp.array([0.1, -0.6, 0.0]))
    np.testing.assert_allclose(np.asarray(uh)[:, 0], [0.0, -0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(np.asarray(xh), [0.0, -1.5, 1.5], atol=1e-6)


def _band_learner(episodes):
    env = bicl.make("route/N3_M3")
    cfg = DDPGConfig(stop_band=0.2, stop_band_episodes=episodes, eval_actor="online")
    return env, DDPG(env, VelocityCodec(env, 0.0, 0.2), cfg, gamma=0.9)


@given(episode=st.integers(0, 3000), raw=st.floats(-1.0, 1.0, allow_nan=False))
def test_stop_band_opens_linearly_over_its_episodes(episode, raw):
    """With ``stop_band_episodes = E`` the greedy policy, exploration and the updates' features
    run the band ``b = 0.2 min(k / E, 1)`` at episode ``k``: none at 0, the whole from E."""
    env, ddpg = _band_learner(1000)
    b = 0.2 * min(episode / 1000, 1.0)
    r = jnp.full((env.n_robots, 1), raw, jnp.float32)
    want = 3.0 * _snap(math.tanh(raw), b)
    codec = ddpg.codec_at(jnp.asarray(episode))
    np.testing.assert_allclose(np.asarray(codec.greedy(env, None, r)[0]), want, atol=1e-5)
    feats = codec.features(env, None, r, None)[:, 0]
    np.testing.assert_allclose(np.asarray(feats) * 3.0, want, atol=1e-5)
    (x, _), _ = codec.explore(env, None, r, jax.random.PRNGKey(0), 0.0, 0.0)
    np.testing.assert_allclose(np.asarray(x), want, atol=1e-5)
    # the learner's greedy policy takes the episode it is evaluated at
    st_ = ddpg.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(1))
    u = np.tanh(np.asarray(ddpg.raw(st_.actor, s))[:, 0])
    x, _ = ddpg.greedy(st_, s, jnp.asarray(episode))
    np.testing.assert_allclose(np.asarray(x), [3.0 * _snap(float(v), b) for v in u], atol=1e-5)


def test_opening_stop_band_lets_an_untrained_actor_move_at_first():
    """An untrained actor's velocities lie near 0: a whole band from the start stops every
    robot, the opening band leaves them their small speeds."""
    env, opening = _band_learner(1000)
    _, whole = _band_learner(0)
    st_ = opening.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(1))
    assert np.all(np.asarray(whole.greedy(st_, s)[0]) == 0.0)
    x0, _ = opening.greedy(st_, s, jnp.asarray(0))
    assert np.all(np.asarray(x0) != 0.0)
    np.testing.assert_array_equal(
        np.asarray(opening.greedy(st_, s, jnp.asarray(5000))[0]),
        np.asarray(whole.greedy(st_, s)[0]),
    )


def test_opening_stop_band_update_follows_the_episode():
    """The updates' target and actor features use the band at the batch's episode: at the
    whole band's episode an update is the whole band's update, at episode 0 the no-band one."""
    env, opening = _band_learner(1000)
    _, whole = _band_learner(0)
    none = DDPG(env, VelocityCodec(env), DDPGConfig(eval_actor="online"), gamma=0.9)
    st_ = opening.init(jax.random.PRNGKey(0))
    batch = _batch(env, jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(2)

    def flat(learner, episode):
        new, losses = learner.update(st_, batch, key, episode=episode)
        return ravel_pytree((new.actor, new.critic))[0], losses["critic_loss"]

    a, la = flat(opening, jnp.asarray(1000))
    b, lb = flat(whole, jnp.asarray(1000))
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    np.testing.assert_allclose(float(la), float(lb), rtol=1e-6)
    c, lc = flat(opening, jnp.asarray(0))
    d, ld = flat(none, jnp.asarray(0))
    np.testing.assert_allclose(np.asarray(c), np.asarray(d), atol=1e-6)
    assert not np.allclose(np.asarray(a), np.asarray(c))


def test_opening_stop_band_checks_its_settings():
    env = bicl.make("route/N3_M3")
    with pytest.raises(ValueError, match="stop_band_episodes must be >= 0"):
        DDPG(
            env, VelocityCodec(env, 0.0, 0.2), DDPGConfig(stop_band=0.2, stop_band_episodes=-1), 0.9
        )
    with pytest.raises(ValueError, match="needs ddpg.stop_band > 0"):
        DDPG(env, VelocityCodec(env), DDPGConfig(stop_band_episodes=100), 0.9)
    _, ddpg = _band_learner(100)
    with pytest.raises(ValueError, match="needs the episode"):
        ddpg.greedy(ddpg.init(jax.random.PRNGKey(0)), env.reset(jax.random.PRNGKey(1)))


@pytest.mark.parametrize("band", [-0.1, 1.0])
def test_stop_band_rejects_values_outside_zero_one(band):
    env, _ = _learner()
    with pytest.raises(ValueError, match="stop band"):
        VelocityCodec(env, 0.0, band)


@pytest.mark.parametrize("critic_time", ["on", "off", "auto"])
@pytest.mark.parametrize("boot", [True, False])
def test_critic_time_switch_hides_the_clock(critic_time, boot):
    """``ddpg.critic_time = off`` (or ``auto`` while time-limit ends are bootstrapped): two
    states that differ only in their step count get the same value from both critics."""
    env = bicl.make("route/N3_M3")
    cfg = DDPGConfig(hidden=(16,), critic_time=critic_time)
    ddpg = DDPG(env, VelocityCodec(env), cfg, gamma=0.9, bootstrap_truncation=boot)
    params = ddpg.init(jax.random.PRNGKey(0)).critic
    s0 = env.reset(jax.random.PRNGKey(1))
    later = s0.replace(t=s0.t + 7)
    feats = jnp.full((env.n_robots, 1), 0.5)
    q0, q7 = np.asarray(ddpg.qs(params, s0, feats)), np.asarray(ddpg.qs(params, later, feats))
    hidden = critic_time == "off" or (critic_time == "auto" and boot)
    assert ddpg.critic_time is (not hidden)
    assert np.array_equal(q0, q7) == hidden
    assert (float(ddpg.q(params, s0, feats)) == float(ddpg.q(params, later, feats))) == hidden


def test_critic_time_rejects_other_values():
    env = bicl.make("route/N3_M3")
    with pytest.raises(ValueError, match="critic_time must be auto, on or off"):
        DDPG(env, VelocityCodec(env), DDPGConfig(critic_time="x"), gamma=0.9)


@pytest.mark.parametrize("episode", [0, 1500, 3000, 9000])
def test_lr_decay_equals_adam_at_the_scaled_learning_rate(episode):
    """With ``lr_end = 0.2`` over 3000 episodes, an update at ``episode`` moves the actor and
    critic as a constant-rate learner at ``lr x (1 - 0.8 min(episode / 3000, 1))`` does."""
    factor = 1.0 - 0.8 * min(episode / 3000, 1.0)
    env, decaying = _learner(lr_end=0.2, lr_decay_episodes=3000, policy_delay=1)
    _, constant = _learner(actor_lr=1e-3 * factor, critic_lr=1e-3 * factor, policy_delay=1)
    st = decaying.init(jax.random.PRNGKey(0))
    a, b = st, st
    for k in range(3):
        batch = _batch(env, jax.random.PRNGKey(20 + k))
        a, _ = decaying.update(a, batch, jax.random.PRNGKey(k), episode=jnp.int32(episode))
        b, _ = constant.update(b, batch, jax.random.PRNGKey(k))
    pairs = zip(
        jax.tree.leaves((a.actor, a.critic)), jax.tree.leaves((b.actor, b.critic)), strict=True
    )
    for x, y in pairs:
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-7)
    moved = jax.tree.leaves(
        jax.tree.map(lambda p, q: float(jnp.abs(p - q).max()), a.actor, st.actor)
    )
    assert max(moved) > 0.0
    with pytest.raises(ValueError, match="needs the episode"):
        decaying.update(st, _batch(env, jax.random.PRNGKey(9)), jax.random.PRNGKey(0))


@pytest.mark.parametrize("ln", [False, True])
def test_critic_layer_norm_normalises_each_hidden_layer(ln):
    """With ``critic_layer_norm`` every hidden pre-activation of the critic is normalised
    (zero mean, unit variance over the layer) before its ReLU: checked against a plain numpy
    forward pass of the critic's own parameters."""
    env, ddpg = _learner(twin_critic=False, critic_layer_norm=ln)
    st = ddpg.init(jax.random.PRNGKey(0))
    params = st.critic["params"]
    assert any("LayerNorm" in k for k in params) == ln
    x = np.asarray(jax.random.normal(jax.random.PRNGKey(1), (ddpg.critic_in,)))
    h = x
    for i in range(len(ddpg.cfg.hidden)):
        d = params[f"Dense_{i}"]
        h = h @ np.asarray(d["kernel"]) + np.asarray(d["bias"])
        if ln:
            g = params[f"LayerNorm_{i}"]
            h = (h - h.mean()) / np.sqrt(h.var() + 1e-6)
            h = h * np.asarray(g["scale"]) + np.asarray(g["bias"])
        h = np.maximum(h, 0.0)
    last = params[f"Dense_{len(ddpg.cfg.hidden)}"]
    want = h @ np.asarray(last["kernel"]) + np.asarray(last["bias"])
    got = ddpg.critic.apply(st.critic, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-5)


def test_critic_hidden_sets_the_critics_widths_and_leaves_the_actors():
    """``critic_hidden`` gives the critics their own layers (checked by a numpy forward pass of
    their parameters); the actors keep ``hidden``; () means the same as ``hidden``."""
    env, ddpg = _learner(twin_critic=False, hidden=(8, 8), critic_hidden=(16, 4, 12))
    st = ddpg.init(jax.random.PRNGKey(0))
    params = st.critic["params"]
    shapes = [params[f"Dense_{i}"]["kernel"].shape for i in range(4)]
    assert shapes == [(ddpg.critic_in, 16), (16, 4), (4, 12), (12, 1)]
    actor = st.actor["params"]
    assert [actor[f"Dense_{i}"]["kernel"].shape[-1] for i in range(2)] == [8, 8]
    h = np.asarray(jax.random.normal(jax.random.PRNGKey(1), (ddpg.critic_in,)))
    x = h
    for i in range(4):
        d = params[f"Dense_{i}"]
        h = h @ np.asarray(d["kernel"]) + np.asarray(d["bias"])
        h = np.maximum(h, 0.0) if i < 3 else h
    got = ddpg.critic.apply(st.critic, jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(got), h, rtol=1e-4, atol=1e-5)
    _, same = _learner(twin_critic=False, hidden=(8, 8))
    assert same.init(jax.random.PRNGKey(0)).critic["params"]["Dense_1"]["kernel"].shape == (8, 8)
    with pytest.raises(ValueError, match="critic_hidden"):
        _learner(critic_hidden=(16, 0))


def test_grid_best_matches_a_loop_over_robots_and_points():
    env, ddpg = _learner(grid_points=5)
    st = ddpg.init(jax.random.PRNGKey(3))
    batch = _batch(env, jax.random.PRNGKey(4), n=4)
    grid = [-1.0, -0.5, 0.0, 0.5, 1.0]
    for b in range(4):
        s = jax.tree.map(lambda a, b=b: a[b], batch.state)
        feats = batch.extra[b]
        target, q_best, q_now = ddpg.grid_best(st.critic, s, feats)
        assert float(q_now) == pytest.approx(float(ddpg.q(st.critic, s, feats)), abs=1e-6)
        for i in range(env.n_robots):
            values = [float(ddpg.q(st.critic, s, feats.at[i, 0].set(g))) for g in grid]
            assert float(target[i]) == grid[int(np.argmax(values))]
            assert float(q_best[i]) == pytest.approx(max(values), abs=1e-6)


def test_grid_pull_counts_only_robots_whose_grid_best_is_better():
    env, ddpg = _learner(grid_points=7)
    st = ddpg.init(jax.random.PRNGKey(5))
    batch = _batch(env, jax.random.PRNGKey(6), n=8)
    for b in range(8):
        s = jax.tree.map(lambda a, b=b: a[b], batch.state)
        feats = batch.extra[b]
        target, q_best, q_now = ddpg.grid_best(st.critic, s, feats)
        want = sum(
            (float(feats[i, 0]) - float(target[i])) ** 2
            for i in range(env.n_robots)
            if float(q_best[i]) > float(q_now)
        )
        assert float(ddpg.grid_pull(st.critic, s, feats)) == pytest.approx(want, abs=1e-6)
    # a robot moved onto its own grid best has nothing better left on the grid
    one = jax.tree.map(lambda a: a[0], batch.state)
    t, _, _ = ddpg.grid_best(st.critic, one, batch.extra[0])
    on_best = batch.extra[0].at[0, 0].set(t[0])
    t2, q2, q_now2 = ddpg.grid_best(st.critic, one, on_best)
    assert float(q2[0]) <= float(q_now2) + 1e-6 and float(t2[0]) == float(t[0])


def test_actor_loss_adds_the_weighted_grid_pull():
    """With one actor step per update, the reported actor loss with the grid search is the
    plain one plus grid_weight x the batch mean of the pull (the critic step is the same)."""
    env, plain = _learner(policy_delay=1)
    _, grid = _learner(policy_delay=1, grid_points=9, grid_weight=0.5)
    st = plain.init(jax.random.PRNGKey(7))
    batch = _batch(env, jax.random.PRNGKey(8), n=16)
    new_p, lp = plain.update(st, batch, jax.random.PRNGKey(9))
    new_g, lg = grid.update(st, batch, jax.random.PRNGKey(9))
    kernel = [np.asarray(n.critic["params"]["Dense_0"]["kernel"]) for n in (new_p, new_g)]
    np.testing.assert_allclose(*kernel)
    obs = jax.vmap(env.observe)(batch.state)
    raw = plain.actor.apply(st.actor, obs)
    pulls = []
    for b in range(16):
        s = jax.tree.map(lambda a, b=b: a[b], batch.state)
        feats = plain.codec.features(env, s, raw[b], None)
        pulls.append(float(grid.grid_pull(new_g.critic, s, feats)))
    assert max(pulls) > 0  # the check below compares something
    assert float(lg["actor_loss"]) == pytest.approx(
        float(lp["actor_loss"]) + 0.5 * np.mean(pulls), rel=1e-4, abs=1e-5
    )
    actors = [np.asarray(ravel_pytree(n.actor)[0]) for n in (new_p, new_g)]
    assert not np.allclose(*actors)


@pytest.mark.parametrize(
    ("cfg", "name"),
    [
        ({"grid_points": 1}, "grid_points"),
        ({"grid_points": -2}, "grid_points"),
        ({"grid_weight": -1.0}, "grid_weight"),
    ],
)
def test_grid_settings_are_checked(cfg, name):
    with pytest.raises(ValueError, match=name):
        _learner(**cfg)


def test_hold_plan_keeps_one_draw_per_block_of_a_loop():
    """Blocks of 1..hold_steps steps from a random phase: held and value are constant inside a
    block (the block boundaries recomputed here by a plain loop), a new block draws anew, and
    over many episodes the held share and the values are as drawn."""
    n, hold_steps, steps, prob = 4, 5, 40, 0.3
    keys = jax.random.split(jax.random.PRNGKey(3), 300)
    plan = jax.jit(
        jax.vmap(
            lambda k: jax.vmap(lambda t: hold_plan(k, t, n, hold_steps, prob))(jnp.arange(steps))
        )
    )
    held, value = (np.asarray(a) for a in plan(keys))  # [episodes, steps, n]
    lengths = set()
    for e in range(len(keys)):
        for i in range(n):
            # the plain loop: a new block wherever (held, value) changes; blocks must all
            # have one length L (the first may be cut short by the phase) with L <= hold_steps
            changes = [t for t in range(1, steps) if value[e, t, i] != value[e, t - 1, i]]
            bounds = [0] + changes + [steps]
            sizes = [b - a for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
            inner = sizes[1:-1]
            if inner:
                length = inner[0]
                assert all(s == length for s in inner) and 1 <= length <= hold_steps
                assert sizes[0] <= length and sizes[-1] <= length
                lengths.add(length)
                for a, b in zip(bounds[:-1], bounds[1:], strict=True):
                    assert len(set(held[e, a:b, i])) == 1
    assert lengths == set(range(1, hold_steps + 1))
    assert held.mean() == pytest.approx(prob, abs=0.02)
    assert value.min() >= -1.0 and value.max() <= 1.0 and abs(value.mean()) < 0.03


def test_explore_holds_the_planned_velocities():
    """With holding on, a held robot's velocity is the plan's value and the others' are the
    plain exploratory draw with the same key; the decay follows the noise std."""
    env, learner = _learner(hold_prob=0.5, hold_steps=3)
    _, plain = _learner()
    ds = learner.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(0))
    k, ek = jax.random.PRNGKey(1), jax.random.PRNGKey(2)
    episode = jnp.asarray(0, jnp.int32)
    for t in range(8):
        (x, _), u = learner.explore(ds, s, k, episode, (ek, jnp.asarray(t)))
        (x0, _), u0 = plain.explore(ds, s, k, episode)
        held, value = hold_plan(ek, jnp.asarray(t), env.n_robots, 3, 0.5)
        want = np.where(np.asarray(held), np.asarray(value), np.asarray(u0[:, 0]))
        np.testing.assert_allclose(np.asarray(u[:, 0]), want, rtol=1e-6)
        np.testing.assert_allclose(np.asarray(x), 3.0 * want, rtol=1e-6)
    # at the end of the noise decay the blocks are held with hold_prob * noise_end / noise_start
    late = jnp.asarray(10**6, jnp.int32)
    _, u0 = plain.explore(ds, s, k, late)
    n_held = 0
    for t in range(60):
        held, _ = hold_plan(ek, jnp.asarray(t), env.n_robots, 3, 0.5 * 0.05 / 0.5)
        _, u = learner.explore(ds, s, k, late, (ek, jnp.asarray(t)))
        np.testing.assert_array_equal(np.asarray(u[:, 0] != u0[:, 0]), np.asarray(held))
        n_held += int(held.sum())
    assert 0 < n_held < 60
    assert learner.episodic and not plain.episodic


def test_team_hold_is_one_plan_shared_by_every_robot():
    """``hold_team``: at every step each robot holds exactly when the single-robot plan of
    the same key does, at its value, while the per-robot plans differ between robots."""
    n, hold_steps, steps = 5, 6, 30
    keys = jax.random.split(jax.random.PRNGKey(7), 50)

    def plans(team, m):
        f = lambda k: jax.vmap(lambda t: hold_plan(k, t, m, hold_steps, 0.4, team))(  # noqa: E731
            jnp.arange(steps)
        )
        return (np.asarray(a) for a in jax.vmap(f)(keys))  # [episodes, steps, m]

    held, value = plans(True, n)
    held1, value1 = plans(False, 1)
    np.testing.assert_array_equal(held, np.repeat(held1, n, axis=2))
    np.testing.assert_array_equal(value, np.repeat(value1, n, axis=2))
    assert 0.2 < held.mean() < 0.6
    own_held, own_value = plans(False, n)
    assert np.any(own_value[..., 0] != own_value[..., 1])  # per robot: not one plan
    assert np.any(own_held[..., 0] != own_held[..., 1])


def test_explore_with_team_hold_moves_the_held_team_together():
    """Where the team's block is held every robot explores at the one held velocity; elsewhere
    the draw is the plain one with the same key."""
    env, learner = _learner(hold_prob=0.6, hold_steps=4, hold_team=True)
    _, plain = _learner()
    ds = learner.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(0))
    k, ek = jax.random.PRNGKey(4), jax.random.PRNGKey(5)
    episode = jnp.asarray(0, jnp.int32)
    n_held = 0
    for t in range(12):
        _, u = learner.explore(ds, s, k, episode, (ek, jnp.asarray(t)))
        _, u0 = plain.explore(ds, s, k, episode)
        held, value = (np.asarray(a) for a in hold_plan(ek, jnp.asarray(t), 1, 4, 0.6))
        want = np.asarray(value[0]) if held[0] else np.asarray(u0[:, 0])
        np.testing.assert_allclose(np.asarray(u[:, 0]), np.broadcast_to(want, (env.n_robots,)))
        n_held += int(held[0])
    assert 0 < n_held < 12


def test_hold_when_stuck_holds_only_after_an_iteration_without_an_arrival():
    """``hold_when_stuck``: while ``stuck`` is False the exploratory velocities are the plain
    learner's, key for key; once an iteration timed out they are the team hold's, and
    ``after_iteration`` sets the flag from the iteration's outcome (only with the setting)."""
    team = {"hold_prob": 0.6, "hold_steps": 4, "hold_team": True}
    env, gated = _learner(**team, hold_when_stuck=True)
    _, always = _learner(**team)
    _, plain = _learner()
    ds = gated.init(jax.random.PRNGKey(0))
    assert not bool(ds.stuck) and always.init(jax.random.PRNGKey(0)).stuck is None
    stuck = gated.after_iteration(ds, jnp.asarray(True))
    assert bool(stuck.stuck) and not bool(gated.after_iteration(stuck, jnp.asarray(False)).stuck)
    assert always.after_iteration(ds, jnp.asarray(True)) is ds
    s = env.reset(jax.random.PRNGKey(0))
    k, ek = jax.random.PRNGKey(4), jax.random.PRNGKey(5)
    episode = jnp.asarray(0, jnp.int32)
    n_held = 0
    for t in range(12):
        ctx = (ek, jnp.asarray(t))
        _, u_free = gated.explore(ds, s, k, episode, ctx)
        _, u_stuck = gated.explore(stuck, s, k, episode, ctx)
        _, u0 = plain.explore(ds, s, k, episode)
        _, u_team = always.explore(ds, s, k, episode, ctx)
        np.testing.assert_array_equal(np.asarray(u_free), np.asarray(u0))
        np.testing.assert_array_equal(np.asarray(u_stuck), np.asarray(u_team))
        n_held += int(np.any(np.asarray(u_team) != np.asarray(u0)))
    assert 0 < n_held < 12  # the two branches differ on this plan


def test_the_loop_marks_an_iteration_stuck_when_every_episode_timed_out():
    """Bi-CL's loop hands the learner whether all of the iteration's episodes ran to the time
    limit: all at ``max_steps`` -> stuck; one shorter (an arrival) -> not."""
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL, BiCLConfig

    env = bicl.make("route/N3_M3")
    cfg = DDPGConfig(hold_prob=0.2, hold_team=True, hold_when_stuck=True)
    algo = BiCL(env, TrainConfig(n_envs=4), BiCLConfig(ddpg=cfg))
    hp = HParams(c=10.0)
    loop = algo._loop(hp)
    carry = loop.init(algo.init(jax.random.PRNGKey(0), hp), jax.random.PRNGKey(1))
    full = jnp.full((4,), env.max_steps, jnp.int32)
    st, _ = loop.finish(carry.replace(length=full))
    assert bool(st.upper.stuck) and int(st.episode) == 4
    st, _ = loop.finish(carry.replace(length=full.at[2].set(17)))
    assert not bool(st.upper.stuck)
    # a whole iteration, with updates: the flag survives them and is the iteration's outcome
    small = TrainConfig(n_envs=4, warmup=32, batch_size=16, updates_per_step=1)
    algo = BiCL(env, small, BiCLConfig(ddpg=cfg))
    state = algo.init(jax.random.PRNGKey(0), hp)
    for i in range(2):
        state, metrics = jax.jit(algo.iteration)(state, hp, jax.random.PRNGKey(2 + i))
        timed_out = float(metrics["episode_length"]) == env.max_steps
        assert bool(state.upper.stuck) == timed_out
    assert int(state.upper.updates) > 0


@pytest.mark.parametrize(
    ("cfg", "name"),
    [
        ({"hold_prob": -0.1}, "hold_prob"),
        ({"hold_prob": 1.5}, "hold_prob"),
        ({"hold_steps": 0}, "hold_steps"),
        ({"hold_when_stuck": True}, "hold_when_stuck needs"),
    ],
)
def test_hold_settings_are_checked(cfg, name):
    with pytest.raises(ValueError, match=name):
        _learner(**cfg)


def test_team_hold_at_hold_prob_zero_explores_as_without_holding():
    """``hold_prob=0`` turns holding off whatever ``hold_team`` says: no episode context is
    asked for and the exploratory velocities are the plain learner's, key for key."""
    env, off = _learner(hold_prob=0.0, hold_team=True)
    _, plain = _learner()
    assert not off.episodic and not plain.episodic
    ds = off.init(jax.random.PRNGKey(0))
    s = env.reset(jax.random.PRNGKey(0))
    for i in range(5):
        k = jax.random.PRNGKey(10 + i)
        _, u = off.explore(ds, s, k, jnp.asarray(0, jnp.int32))
        _, u0 = plain.explore(ds, s, k, jnp.asarray(0, jnp.int32))
        np.testing.assert_array_equal(np.asarray(u), np.asarray(u0))


@pytest.mark.parametrize("which", ["online", "target"])
def test_eval_actor_picks_the_greedy_policys_actor(which):
    """``ddpg.eval_actor``: the greedy velocities are ``v_max tanh`` of the named actor's output,
    computed here by hand, and after an update (online and target actors apart) the two
    settings give different velocities from the same learner state."""
    env, ddpg = _learner(eval_actor=which, policy_delay=1)
    st = ddpg.init(jax.random.PRNGKey(0))
    st, _ = ddpg.update(st, _batch(env, jax.random.PRNGKey(1)), jax.random.PRNGKey(2))
    s = RouteState(pos=jnp.array([1.0, 5.0, 9.0]), t=jnp.array(3, jnp.int32))
    params = st.actor_target if which == "target" else st.actor
    obs = env.observe(s)
    by_hand = [
        float(env.params.v_max) * math.tanh(float(ddpg.actor.apply(params, obs)[i, 0]))
        for i in range(env.n_robots)
    ]
    x, y = ddpg.greedy(st, s)
    assert y is None
    np.testing.assert_allclose(np.asarray(x), by_hand, rtol=1e-5, atol=1e-6)
    other = _learner(eval_actor="online" if which == "target" else "target")[1]
    assert not np.allclose(np.asarray(other.greedy(st, s)[0]), np.asarray(x))


def test_eval_actor_refuses_other_values():
    with pytest.raises(ValueError, match="ddpg.eval_actor must be online, target or average"):
        _learner(eval_actor="best")
    with pytest.raises(ValueError, match="ddpg.average_tau"):
        _learner(eval_actor="average", average_tau=0.0)


def test_average_actor_is_the_slow_polyak_recursion_of_the_actor_steps():
    """``eval_actor = "average"``: the greedy policy's actor is ``a <- (1 - r) a + r actor``
    after each actor step (rate ``average_tau``), recomputed here from the online actors the
    updates produce; critic-only updates (``policy_delay = 2``) leave it alone; the other
    settings keep no such average (``None``, so their states are as before)."""
    env, ddpg = _learner(eval_actor="average", average_tau=0.3, policy_delay=2)
    st = ddpg.init(jax.random.PRNGKey(0))
    flat = lambda p: ravel_pytree(p)[0]  # noqa: E731
    by_hand = np.asarray(flat(st.actor))
    np.testing.assert_array_equal(np.asarray(flat(st.actor_average)), by_hand)
    for i in range(4):
        st, _ = ddpg.update(st, _batch(env, jax.random.PRNGKey(10 + i)), jax.random.PRNGKey(i))
        if i % 2 == 0:  # updates 0 and 2 are the actor steps
            by_hand = 0.7 * by_hand + 0.3 * np.asarray(flat(st.actor))
        np.testing.assert_allclose(
            np.asarray(flat(st.actor_average)), by_hand, rtol=1e-5, atol=1e-7
        )
    assert not np.allclose(np.asarray(flat(st.actor_average)), np.asarray(flat(st.actor_target)))
    s = RouteState(pos=jnp.array([1.0, 5.0, 9.0]), t=jnp.array(3, jnp.int32))
    raw = ddpg.actor.apply(st.actor_average, env.observe(s))[:, 0]
    x, _ = ddpg.greedy(st, s)
    np.testing.assert_allclose(
        np.asarray(x), float(env.params.v_max) * np.tanh(np.asarray(raw)), rtol=1e-5, atol=1e-6
    )
    for which in ("online", "target"):
        assert _learner(eval_actor=which)[1].init(jax.random.PRNGKey(0)).actor_average is None


def test_shared_actor_is_one_network_each_robot_runs_on_its_own_observation():
    """``ddpg.share_actor``: one parameter set (no robot axis); each robot's raw output is
    the MLP applied by hand to its own observation row, on one state and on a batch; an
    update moves the shared parameters and keeps them finite."""
    env, ddpg = _learner(share_actor=True, hidden=(8,), policy_delay=1)
    st = ddpg.init(jax.random.PRNGKey(0))
    kernel = st.actor["params"]["Dense_0"]["kernel"]
    assert kernel.shape == (env.obs_dim, 8)  # no leading [n_robots] axis
    s = RouteState(pos=jnp.array([1.0, 5.0, 9.0]), t=jnp.array(3, jnp.int32))
    obs = np.asarray(env.observe(s), np.float64)
    p = jax.tree.map(lambda a: np.asarray(a, np.float64), st.actor["params"])
    for i in range(env.n_robots):
        h = np.maximum(obs[i] @ p["Dense_0"]["kernel"] + p["Dense_0"]["bias"], 0.0)
        out = h @ p["Dense_1"]["kernel"] + p["Dense_1"]["bias"]
        np.testing.assert_allclose(np.asarray(ddpg.raw(st.actor, s))[i], out, rtol=1e-4, atol=1e-6)
    batch = _batch(env, jax.random.PRNGKey(1))
    obs_b = jax.vmap(env.observe)(batch.state)
    one_by_one = jax.vmap(lambda o: ddpg.actor.apply(st.actor, o))(obs_b)
    np.testing.assert_allclose(ddpg.actor.apply(st.actor, obs_b), one_by_one, rtol=1e-5)
    new, _ = ddpg.update(st, batch, jax.random.PRNGKey(2))
    moved = new.actor["params"]["Dense_0"]["kernel"]
    assert np.isfinite(np.asarray(moved)).all() and not np.allclose(moved, kernel)
