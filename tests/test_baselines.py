"""Baselines in the full action space (MADDPG, QMIX, MAPPO): codecs against brute force, masks
never violated, GAE against a plain loop, QMIX monotonicity, and short runs that learn.

Configs are tiny (networks, batches, evaluation episodes) because compile time dominates.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bicl
from bicl.algos.base import ALGORITHMS, HParams, TrainConfig, get_algorithm
from bicl.algos.maddpg import MADDPGConfig
from bicl.algos.mappo import MAPPOConfig
from bicl.algos.qmix import QMIXBaselineConfig
from bicl.errors import BiclError
from bicl.learners.codecs import ProductCodec
from bicl.learners.ddpg import DDPGConfig
from bicl.learners.ppo import PPOConfig, gae
from bicl.learners.qmix import QMIXConfig, QMIXRecord
from bicl.rl.evaluation import rollout
from bicl.rl.trainer import init_runs, make_chunk, stack_hparams
from bicl.tasks.graph import GraphState
from bicl.tasks.protocol import ContinuousMoves
from bicl.tasks.route.env import RouteState

SMALL = (32, 32)


def _small_cfg(name: str):
    if name == "maddpg":
        return MADDPGConfig(ddpg=DDPGConfig(hidden=SMALL))
    if name == "qmix":
        return QMIXBaselineConfig(qmix=QMIXConfig(hidden=SMALL, mixer_embed=16))
    return MAPPOConfig(ppo=PPOConfig(hidden=SMALL))


def _small_train(**kw) -> TrainConfig:
    base = dict(n_envs=8, eval_every=8, eval_episodes=2, batch_size=32, buffer_size=4000)
    return TrainConfig(**{**base, "warmup": 64, **kw})


def _random_states(env, key, count):
    if isinstance(env.move_space, ContinuousMoves):
        pos = jax.random.uniform(key, (count, env.n_robots)) * env.params.length
        return RouteState(pos=pos, t=jnp.zeros((count,), jnp.int32))
    node = jax.random.randint(key, (count, env.n_robots), 0, env.n_nodes)
    return GraphState(node=node.astype(jnp.int32), t=jnp.zeros((count,), jnp.int32))


def test_registered():
    for name in ("maddpg", "qmix", "mappo"):
        assert name in ALGORITHMS and get_algorithm(name).name == name


def test_maddpg_rejects_discrete_moves():
    with pytest.raises(BiclError, match="continuous moves"):
        get_algorithm("maddpg")(bicl.make("graph/dense_3_5/0"), _small_train())


@pytest.mark.parametrize("name", ["graph/dense_3_5/0", "route/N3_M3"])
def test_product_codec_matches_brute_force(name):
    """mask[i, k * Y + g] == move k valid for i and guard g feasible for i after move k, with
    the other robots' moves arbitrary; decode inverts the enumeration order."""
    env = bicl.make(name)
    codec = ProductCodec(env)
    n, Y = env.n_robots, env.n_guards
    continuous = isinstance(env.move_space, ContinuousMoves)
    if continuous:
        moves = np.linspace(-env.params.v_max, env.params.v_max, 7)
        assert np.allclose(moves, np.arange(-3, 4))  # v_max = 3: the integer speeds
    else:
        moves = np.arange(env.n_nodes)
    states = _random_states(env, jax.random.PRNGKey(0), 6)
    other = np.random.default_rng(0)
    for b in range(6):
        s = jax.tree.map(lambda a, b=b: a[b], states)
        got = np.asarray(codec.mask(env, s))
        mm = np.ones((n, len(moves)), bool) if continuous else np.asarray(env.move_mask(s))
        want = np.zeros((n, len(moves) * Y), bool)
        for i, k in itertools.product(range(n), range(len(moves))):
            x = other.choice(moves, size=n).astype(np.float32 if continuous else np.int32)
            x[i] = moves[k]
            gm = np.asarray(env.guard_mask(s, jnp.asarray(x)))[i]
            for g in range(Y):
                want[i, k * Y + g] = mm[i, k] and gm[g]
        np.testing.assert_array_equal(got, want)
        assert got.any(axis=1).all()  # every robot always has a valid option (stay, no guard)
    options = list(itertools.product(range(len(moves)), range(Y)))
    x, y = codec.decode(env, None, jnp.arange(len(options)))
    np.testing.assert_allclose(np.asarray(x), [moves[k] for k, _ in options])
    np.testing.assert_array_equal(np.asarray(y), [g for _, g in options])


def _loop_gae(reward, value, next_value, terminated, ended, active, gamma, lam):
    """Plain loops: A_t = sum_l (gamma lam)^l delta_{t+l} up to the episode's last step."""
    T, E = reward.shape
    adv = np.zeros((T, E))
    for e in range(E):
        for t in range(T):
            if not active[t, e]:
                continue
            total, w = 0.0, 1.0
            for u in range(t, T):
                boot = 0.0 if terminated[u, e] else gamma * next_value[u, e]
                total += w * (reward[u, e] + boot - value[u, e])
                if ended[u, e]:
                    break
                w *= gamma * lam
            adv[t, e] = total
    return adv


def test_gae_matches_plain_loop():
    """Episode ends by termination (no bootstrap), by truncation (bootstrap from V(s_T)), and
    padding after the end (advantage 0)."""
    T = 9
    rng = np.random.default_rng(1)
    reward, value, next_value = (rng.normal(size=(T, 3)).astype(np.float32) for _ in range(3))
    ends = [4, T - 1, 1]  # env 0 terminates at 4; env 1 is truncated at T-1; env 2 ends at 1
    terminated = np.zeros((T, 3), bool)
    ended = np.zeros((T, 3), bool)
    active = np.zeros((T, 3), bool)
    for e, end in enumerate(ends):
        ended[end, e] = True
        terminated[end, e] = e != 1
        active[: end + 1, e] = True
    args = (reward, value, next_value, terminated, ended, active, 0.97, 0.9)
    adv, target = gae(*(jnp.asarray(a) for a in args[:6]), 0.97, 0.9)
    want = _loop_gae(*args)
    np.testing.assert_allclose(np.asarray(adv), want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(target), np.where(active, want + value, value), atol=1e-5)
    assert np.all(np.asarray(adv)[~active] == 0.0)


@pytest.mark.parametrize("env_name", ["graph/dense_3_5/0", "route/N3_M3"])
def test_qmix_baseline_mixer_is_monotonic(env_name):
    """dQ_tot / dQ^i >= 0 for the baseline's mixer at states of its task (the route mixer has
    the LayerNorm state embedding, qmix.layer_norm = auto)."""
    env = bicl.make(env_name)
    algo = get_algorithm("qmix")(env, _small_train(), _small_cfg("qmix"))
    assert algo.learner.mixer.layer_norm == isinstance(env.move_space, ContinuousMoves)
    qmix = algo.learner
    params = qmix.init(jax.random.PRNGKey(0)).params["mixer"]
    states = _random_states(env, jax.random.PRNGKey(1), 16)
    for b in range(16):
        s = env.state_vector(jax.tree.map(lambda a, b=b: a[b], states))
        q = jax.random.normal(jax.random.PRNGKey(b), (env.n_robots,)) * 3.0
        grad = jax.grad(lambda qq, s=s: qmix.mixer.apply(params, qq, s))(q)
        assert np.all(np.asarray(grad) >= 0.0)


def test_qmix_layer_norm_choice_is_checked():
    with pytest.raises(BiclError, match="layer_norm must be auto, on or off"):
        from bicl.experiments.runner import resolve

        resolve("route/N3_M3", "qmix", episodes=200, config={"qmix.layer_norm": "maybe"})


@pytest.mark.parametrize("mixer_time", ["on", "off"])
def test_qmix_mixer_time_switch_hides_the_clock(mixer_time):
    """With ``qmix.mixer_time = off`` the joint value of two states that differ only in their
    step count is the same; with ``on`` it is not."""
    env = bicl.make("graph/dense_3_5/0")
    cfg = QMIXBaselineConfig(qmix=QMIXConfig(hidden=SMALL, mixer_embed=16, mixer_time=mixer_time))
    algo = get_algorithm("qmix")(env, _small_train(), cfg)
    qmix = algo.learner
    params = qmix.init(jax.random.PRNGKey(0)).params
    s0 = env.reset(jax.random.PRNGKey(1))
    later = s0.replace(t=s0.t + 7)
    a = jnp.zeros(env.n_robots, jnp.int32)
    q0, q7 = float(qmix.q_tot(params, s0, a)), float(qmix.q_tot(params, later, a))
    assert (q0 == q7) == (mixer_time == "off")
    # auto: no clock while time-limit ends are bootstrapped (the default), a clock otherwise
    for boot in (True, False):
        auto = QMIXBaselineConfig(qmix=QMIXConfig(hidden=SMALL, mixer_embed=16))
        learner = get_algorithm("qmix")(env, _small_train(bootstrap_truncation=boot), auto).learner
        assert learner.mixer_time is (not boot)
    with pytest.raises(ValueError, match="mixer_time must be auto, on or off"):
        bad = QMIXBaselineConfig(qmix=QMIXConfig(mixer_time="x"))
        get_algorithm("qmix")(env, _small_train(), bad)


CASES = [
    ("maddpg", "route/N3_M3"),
    ("qmix", "route/N3_M3"),
    ("qmix", "graph/dense_3_10/0"),
    ("mappo", "route/N3_M3"),
    ("mappo", "graph/dense_3_10/0"),
]


@pytest.mark.parametrize("algo_name,env_name", CASES)
def test_masks_never_violated(algo_name, env_name):
    """Every move and guard executed by the exploratory policy (start of training: the most
    random) and by the decentralised policy is valid: moves in ``move_mask`` (route:
    ``|x| <= v_max``), guards in ``guard_mask(s, x)``."""
    env = bicl.make(env_name)
    algo = get_algorithm(algo_name)(env, _small_train(), _small_cfg(algo_name))
    st = algo.init(jax.random.PRNGKey(0), HParams())
    policies = [algo.exploration_policy(st), algo.decentralised_policy(st)]

    def valid(s, x, y):
        gm = env.guard_mask(s, x)[jnp.arange(env.n_robots), y]
        if isinstance(env.move_space, ContinuousMoves):
            mv = jnp.abs(x) <= env.params.v_max
        else:
            mv = env.move_mask(s)[jnp.arange(env.n_robots), x]
        return mv & gm & (y >= 0) & (y < env.n_guards)

    def check(policy, key):
        r = rollout(env, policy, key)
        ok = jax.vmap(valid)(r.states, r.x, r.y)  # [T, n]
        return (
            jnp.sum(r.active),
            jnp.all(ok | ~r.active[:, None]),
            jnp.sum(r.active & (r.y > 0).any(1)),
        )

    keys = jax.random.split(jax.random.PRNGKey(1), 32)
    # one compiled program for both policies (compile time dominates)
    results = jax.jit(lambda ks: [jax.vmap(lambda k, p=p: check(p, k))(ks) for p in policies])(keys)
    for (_, ok, _), what in zip(results, ("exploratory", "decentralised"), strict=True):
        assert bool(jnp.all(ok)), f"{algo_name}'s {what} policy executed an invalid move or guard"
    n_steps, _, n_guarded = results[0]
    assert int(n_steps.sum()) > 300 and int(n_guarded.sum()) > 0  # guards were actually used


@pytest.mark.parametrize(
    "algo_name,env_name",
    [("maddpg", "route/N3_M3"), ("qmix", "graph/dense_3_5/0"), ("mappo", "graph/dense_3_5/0")],
)
def test_short_training_improves_return(algo_name, env_name):
    """A few dozen to a few hundred episodes beat the untrained decentralised return (2 seeds)."""
    env = bicl.make(env_name)
    tc = _small_train(eval_every=32)
    algo = get_algorithm(algo_name)(env, tc, _small_cfg(algo_name))
    hps = stack_hparams([HParams(), HParams()])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(0), 2), hps)
    _, start = make_chunk(algo, 0)(runs, hps)
    start = np.asarray(start["t_reward"])
    chunk = make_chunk(algo, 4)
    best = np.full_like(start, -np.inf)
    for _ in range(16):  # up to 512 episodes; stops as soon as both seeds improved
        runs, m = chunk(runs, hps)
        best = np.maximum(best, np.asarray(m["t_reward"]))
        if np.all(best > start + 5.0):
            break
    assert np.all(best > start + 5.0), (start, best)
    assert all(np.all(np.isfinite(np.asarray(v))) for v in m.values())


@pytest.mark.parametrize(
    "algo_name,env_name,overrides",
    [
        ("maddpg", "route/N3_M3", {"max_steps": 15}),
        ("qmix", "graph/dense_3_5/0", {}),
        ("mappo", "graph/dense_3_5/0", {}),
    ],
)
def test_runner_run_directory(algo_name, env_name, overrides, tmp_path):
    """``bicl train --algo X`` end to end (tiny): summary fields as for Bi-CL, RL-Reward equal to
    T-Reward and R-Gap 0 (no optimiser), and a checkpoint that restores."""
    from bicl.experiments import runner

    config = {
        "n_envs": 8, "eval_every": 16, "eval_episodes": 2, "batch_size": 16,
        "buffer_size": 256, "warmup": 32, "reference": False,
    }  # fmt: skip
    res = runner.train(
        env_name, algo_name, out=tmp_path / "run", seeds=1, episodes=16, overrides=overrides,
        config=config, progress=False,
    )  # fmt: skip
    s = res.summary
    assert s["algo"] == algo_name and s["episodes"] == 16
    assert s["rl_reward_mean"] == s["t_reward_mean"] and s["r_gap_mean"] == 0.0
    assert len(s["params_sha256"]) == 64
    _, runs, history, _ = runner.load_run(res.out)
    assert history[-1]["episode"] == 16 and int(runs.algo.episode[0]) == 16


@pytest.mark.parametrize("period", [0, 1, 3])
def test_onpolicy_noise_period(period):
    """``noise_period``: 1 hands ``act`` fresh step keys only; k > 1 one noise key per env for
    each block of k steps; 0 one per env for the whole episode. Different envs never share."""
    from bicl.rl.onpolicy import OnPolicyLoop

    env = bicl.make("route/N3_M3", max_steps=7)

    def act(_, es, key, noise_key=None):
        z = jax.random.normal(key if noise_key is None else noise_key, ())
        x = jnp.full((env.n_robots,), 0.1)  # slow: no episode ends before the horizon
        extra = {"z": z, "has_noise": jnp.asarray(noise_key is not None)}
        return x, jnp.zeros((env.n_robots,), jnp.int32), extra

    loop = OnPolicyLoop(env, 4, 0.99, act, lambda s, t, k: (s, {}), noise_period=period)
    traj, _, _ = loop.collect(None, jax.random.PRNGKey(0))
    z = np.asarray(traj.extra["z"])  # [T, E]
    assert bool(np.all(traj.extra["has_noise"])) == (period != 1)
    blocks = np.zeros(7) if period == 0 else np.arange(7) // period
    for t in range(7):
        for u in range(7):
            assert np.all((z[t] == z[u]) == (blocks[t] == blocks[u])), (t, u)
    assert len(np.unique(z[0])) == 4  # every env its own draw


def test_gaussian_policy_noise_key_sets_the_offset():
    """With a noise key the velocity draw is ``mu + sigma * N(0, 1)`` from that key whatever the
    mean, so steps sharing the key share the offset; the guard stays feasible."""
    from bicl.learners.codecs import GaussianGuardPolicy

    env = bicl.make("route/N3_M3")
    codec = GaussianGuardPolicy(env)
    s = env.reset(jax.random.PRNGKey(0))
    nk = jax.random.PRNGKey(5)
    offsets = []
    for i, pre in enumerate((-0.7, 0.0, 0.4)):
        raw = jnp.zeros((env.n_robots, codec.raw_dim + 1)).at[:, 0].set(pre)
        raw = raw.at[:, -1].set(jnp.log(0.3))
        (x, y), rec = codec.sample(env, s, raw, jax.random.PRNGKey(i), nk)
        offsets.append(np.asarray(rec["u"]) - np.tanh(pre))
        assert bool(jnp.all(env.guard_mask(s, x)[jnp.arange(env.n_robots), y]))
    np.testing.assert_allclose(offsets[0], offsets[1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(offsets[0], offsets[2], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(offsets[0], 0.3 * np.asarray(jax.random.normal(nk, (3,))), rtol=1e-5)


def test_mappo_route_team_crosses():
    """MAPPO on the route task leaves the start: every seed beats the team that stands still
    (-60 on N3_M3), which white velocity noise never did (its mean ran into the start wall).
    With one noise draw per episode (``ppo.noise_period = 0``) a few hundred episodes suffice."""
    env = bicl.make("route/N3_M3")
    tc = _small_train(eval_every=40, eval_episodes=4)
    algo = get_algorithm("mappo")(env, tc, _small_cfg("mappo"))
    assert algo.cfg.ppo.noise_period == 0 and not algo.ppo.value_time  # the defaults under test
    hps = stack_hparams([HParams(), HParams()])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(0), 2), hps)
    chunk = make_chunk(algo, 5)
    best = np.full(2, -np.inf)
    for _ in range(25):  # up to 1000 episodes; stops once both seeds crossed
        runs, m = chunk(runs, hps)
        best = np.maximum(best, np.asarray(m["t_reward"]))
        if np.all(best > -55.0):
            break
    assert np.all(best > -55.0), best


@pytest.mark.parametrize("env_name", ["route/N3_M3", "graph/dense_3_10/0"])
def test_value_time_input(env_name):
    """``ppo.value_time``: auto hides the time feature from V(s) when bootstrapping through
    time-limit ends (the default) and shows it otherwise; off/on force it."""
    from bicl.learners.codecs import CategoricalPolicy, GaussianGuardPolicy
    from bicl.learners.ppo import PPO

    env = bicl.make(env_name)
    codec = (
        GaussianGuardPolicy(env)
        if isinstance(env.move_space, ContinuousMoves)
        else CategoricalPolicy(ProductCodec(env))
    )
    s0 = env.reset(jax.random.PRNGKey(0))
    s1 = s0.replace(t=s0.t + 17)
    assert float(env.state_vector(s1)[env.time_feature]) == pytest.approx(17 / env.max_steps)
    for choice, boot, sees in [
        ("auto", True, False), ("auto", False, True), ("on", True, True), ("off", False, False),
    ]:  # fmt: skip
        ppo = PPO(env, codec, PPOConfig(hidden=SMALL, value_time=choice), 0.99, boot)
        ps = ppo.init(jax.random.PRNGKey(1))
        v0, v1 = float(ppo.value(ps.critic, s0)), float(ppo.value(ps.critic, s1))
        assert (v0 != v1) == sees, (choice, boot)
    with pytest.raises(BiclError, match="value_time must be auto, on or off"):
        from bicl.experiments.runner import resolve

        resolve(env_name, "mappo", episodes=200, config={"ppo.value_time": "sometimes"})


def test_noise_period_is_checked():
    from bicl.experiments.runner import resolve

    with pytest.raises(BiclError, match="noise_period must be >= 0"):
        resolve("route/N3_M3", "mappo", episodes=200, config={"ppo.noise_period": -1})


@pytest.mark.parametrize("episode", [0, 500, 2000])
def test_qmix_lr_decay_equals_adam_at_the_scaled_rate(episode):
    """``qmix.lr_end = 0.5`` over 1000 episodes: an update at ``episode`` moves the parameters
    as a constant-rate learner at ``lr x (1 - 0.5 min(episode / 1000, 1))`` does."""
    from bicl.rl.transition import Transition

    env = bicl.make("graph/dense_3_5/0")
    factor = 1.0 - 0.5 * min(episode / 1000, 1.0)

    def learner(**kw):
        cfg = QMIXBaselineConfig(qmix=QMIXConfig(hidden=SMALL, mixer_embed=16, **kw))
        return get_algorithm("qmix")(env, _small_train(), cfg).learner

    decaying = learner(lr_end=0.5, lr_decay_episodes=1000)
    constant = learner(lr=5e-4 * factor)
    ks = jax.random.split(jax.random.PRNGKey(3), 4)
    n, B = env.n_robots, 32
    batch = Transition(
        state=_random_states(env, ks[0], B),
        x=jnp.zeros((B, n), jnp.int32),
        y=jnp.zeros((B, n), jnp.int32),
        reward=jax.random.normal(ks[1], (B,)),
        next_state=_random_states(env, ks[2], B),
        terminated=jnp.zeros((B,), bool),
        valid=jnp.ones((B,), bool),
        ended=jnp.zeros((B,), bool),
        extra=QMIXRecord(
            options=jax.random.randint(ks[3], (B, n), 0, decaying.codec.n_options),
            explored=jnp.zeros((B,), bool),
        ),
    )
    st = decaying.init(jax.random.PRNGKey(0))
    a, _ = decaying.update(st, batch, jax.random.PRNGKey(1), episode=jnp.int32(episode))
    b, _ = constant.update(st, batch, jax.random.PRNGKey(1))
    for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-8)
    assert not all(
        np.array_equal(x, y)
        for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(st.params), strict=True)
    )
    with pytest.raises(ValueError, match="needs the episode"):
        decaying.update(st, batch, jax.random.PRNGKey(1))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_qmix_overestimate_weight_scales_only_overestimates(sign):
    """``qmix.overestimate_weight = 0.25``: when every target lies far above Q_tot (reward
    +100) the TD loss is the plain one; when every target lies far below (reward -100) it is a
    quarter of it. Out-of-range weights are refused."""
    from bicl.rl.transition import Transition

    env = bicl.make("graph/dense_3_5/0")

    def learner(**kw):
        cfg = QMIXBaselineConfig(qmix=QMIXConfig(hidden=SMALL, mixer_embed=16, **kw))
        return get_algorithm("qmix")(env, _small_train(), cfg).learner

    plain, optimistic = learner(), learner(overestimate_weight=0.25)
    ks = jax.random.split(jax.random.PRNGKey(5), 2)
    n, B = env.n_robots, 32
    states = _random_states(env, ks[0], B)
    # staying without a guard (option node * Y of the product codec) is valid in every state
    batch = Transition(
        state=states,
        x=jnp.zeros((B, n), jnp.int32),
        y=jnp.zeros((B, n), jnp.int32),
        reward=jnp.full((B,), 100.0 * sign),
        next_state=_random_states(env, ks[1], B),
        terminated=jnp.zeros((B,), bool),
        valid=jnp.ones((B,), bool),
        ended=jnp.zeros((B,), bool),
        extra=QMIXRecord(
            options=(states.node * plain.codec.n_guards).astype(jnp.int32),
            explored=jnp.zeros((B,), bool),
        ),
    )
    st = plain.init(jax.random.PRNGKey(0))
    _, a = plain.update(st, batch, jax.random.PRNGKey(1))
    _, b = optimistic.update(st, batch, jax.random.PRNGKey(1))
    expected = 1.0 if sign > 0 else 0.25
    assert float(a["td_loss"]) > 1e3
    np.testing.assert_allclose(float(b["td_loss"]), expected * float(a["td_loss"]), rtol=1e-5)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="overestimate_weight must be in"):
            learner(overestimate_weight=bad)
