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
from bicl.envs.graph import GraphState
from bicl.envs.protocol import ContinuousMoves
from bicl.envs.route import RouteState
from bicl.errors import BiclError
from bicl.evaluation import rollout
from bicl.learners.codecs import ProductCodec
from bicl.learners.ddpg import DDPGConfig
from bicl.learners.ppo import PPOConfig, gae
from bicl.learners.qmix import QMIXConfig
from bicl.training.trainer import init_runs, make_chunk, stack_hparams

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
        from bicl.training.runner import resolve

        resolve("route/N3_M3", "qmix", episodes=200, config={"qmix.layer_norm": "maybe"})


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
    from bicl.training import runner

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
