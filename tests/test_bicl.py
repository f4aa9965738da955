"""Bi-CL algorithm: lower-level wiring, imitation learning, QMIX mixer, and learning itself."""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bicl
from bicl.algos.base import HParams, TrainConfig
from bicl.algos.bicl import BiCL, BiCLConfig
from bicl.errors import InvalidParamError
from bicl.learners.imitation import Imitation, ImitationConfig
from bicl.rl.networks import QMixer
from bicl.rl.trainer import init_runs, make_chunk, stack_hparams
from bicl.tasks.route.env import RouteState


def _random_route_states(env, key, count):
    k1, k2 = jax.random.split(key)
    pos = jax.random.uniform(k1, (count, env.n_robots)) * env.params.length
    x = jax.random.uniform(k2, (count, env.n_robots), minval=-3.0, maxval=3.0)
    return RouteState(pos=pos, t=jnp.zeros((count,), jnp.int32)), x


def _brute_force(env, state, x, probs, c):
    """Plain loop over every joint guard: best value of U - c * sum 2 (1 - p)."""
    mask = np.asarray(env.guard_mask(state, x))
    best = -np.inf
    for y in itertools.product(range(env.n_guards), repeat=env.n_robots):
        if not all(mask[i, g] for i, g in enumerate(y)):
            continue
        val = float(env.utility(state, x, jnp.asarray(y)))
        if probs is not None:
            val -= c * sum(2.0 * (1.0 - float(probs[i, g])) for i, g in enumerate(y))
        best = max(best, val)
    return best


@pytest.fixture(scope="module")
def route_algo():
    env = bicl.make("route/N3_M3")
    return BiCL(env, TrainConfig(n_envs=4, batch_size=32, buffer_size=512, warmup=64))


def test_zero_penalty_gives_unpenalised_argmax(route_algo):
    """c = 0: y* maximises U alone, whatever eta says."""
    algo, env = route_algo, route_algo.env
    st = algo.init(jax.random.PRNGKey(0), HParams(c=0.0))
    states, xs = _random_route_states(env, jax.random.PRNGKey(1), 12)
    for i in range(12):
        s = jax.tree.map(lambda a, i=i: a[i], states)
        y = algo._lower_level(st, HParams(c=0.0), s, xs[i])
        got = float(env.utility(s, xs[i], y))
        assert got == pytest.approx(_brute_force(env, s, xs[i], None, 0.0), abs=1e-5)


def test_penalty_uses_schedule_and_eta(route_algo):
    """After the schedule's midpoint with a large c, y* follows eta's (feasible) choice."""
    algo, env = route_algo, route_algo.env
    hp = HParams(c=1000.0, penalty_rate=1.0, h=0.0)
    st = algo.init(jax.random.PRNGKey(0), hp).replace(episode=jnp.asarray(50, jnp.int32))
    assert float(algo.c_k(st, hp)) == pytest.approx(1000.0, rel=1e-6)
    states, xs = _random_route_states(env, jax.random.PRNGKey(2), 20)
    for i in range(20):
        s = jax.tree.map(lambda a, i=i: a[i], states)
        probs = algo.eta.probs(st.eta.params, s, xs[i])
        y = algo._lower_level(st, hp, s, xs[i])
        # with this penalty the optimum is eta's mode, up to eta's near-ties
        obj_y = float(env.utility(s, xs[i], y)) - 1000.0 * float(
            jnp.sum(2 * (1 - probs[jnp.arange(env.n_robots), y]))
        )
        assert obj_y == pytest.approx(_brute_force(env, s, xs[i], probs, 1000.0), abs=1e-2)
        assert np.all(np.asarray(env.guard_mask(s, xs[i]))[np.arange(env.n_robots), y])


def test_imitation_loss_decreases_on_fixed_batch():
    env = bicl.make("route/N3_M3")
    eta = Imitation(env, ImitationConfig())
    st = eta.init(jax.random.PRNGKey(0))
    states, xs = _random_route_states(env, jax.random.PRNGKey(3), 256)
    y_star = jax.vmap(lambda s, x: bicl.solve_guards(env, s, x))(states, xs)
    valid = jnp.ones((256,), bool)
    update = jax.jit(eta.update)
    first = float(eta.loss(st.params, states, xs, y_star, valid))
    for _ in range(150):
        st, _ = update(st, states, xs, y_star, valid)
    last = float(eta.loss(st.params, states, xs, y_star, valid))
    assert last < 0.5 * first
    # and the greedy guards it learned are feasible and mostly equal y*
    y_hat = jax.vmap(lambda s, x: eta.greedy(st.params, s, x))(states, xs)
    assert float(jnp.mean(y_hat == y_star)) > 0.9


def test_quadratic_imitation_loss_is_paper_form():
    """loss="quadratic" is E||e(y*) - e(yhat)||^2 = 2 (1 - p(y*)), averaged."""
    env = bicl.make("route/N3_M3")
    eta = Imitation(env, ImitationConfig(loss="quadratic"))
    st = eta.init(jax.random.PRNGKey(0))
    states, xs = _random_route_states(env, jax.random.PRNGKey(4), 8)
    y_star = jax.vmap(lambda s, x: bicl.solve_guards(env, s, x))(states, xs)
    probs = jax.vmap(lambda s, x: eta.probs(st.params, s, x))(states, xs)
    expected = 0.0
    for b in range(8):
        for i in range(env.n_robots):
            onehot = np.eye(env.n_guards)[int(y_star[b, i])]
            expected += sum(
                float(probs[b, i, g]) * np.sum((onehot - np.eye(env.n_guards)[g]) ** 2)
                for g in range(env.n_guards)
            )
    expected /= 8 * env.n_robots
    got = float(eta.loss(st.params, states, xs, y_star, jnp.ones((8,), bool)))
    assert got == pytest.approx(expected, rel=1e-4)


def test_qmix_mixer_is_monotonic():
    mixer = QMixer(n_agents=4, embed=8)
    key = jax.random.PRNGKey(0)
    params = mixer.init(key, jnp.zeros(4), jnp.zeros(6))
    for k in jax.random.split(key, 10):
        kq, ks = jax.random.split(k)
        q, s = jax.random.normal(kq, (4,)), jax.random.normal(ks, (6,))
        grad = jax.grad(lambda qq, ss=s: mixer.apply(params, qq, ss))(q)
        assert np.all(np.asarray(grad) >= 0.0)


def _short_run(name, chunks, done=None):
    """Up to ``chunks`` chunks of 10 iterations (80 episodes); stops early once
    ``done(start, curve)`` holds (the caller's assertion can then no longer change)."""
    env = bicl.make(name)
    tc = TrainConfig(n_envs=8, eval_every=80, batch_size=64, buffer_size=5000, warmup=256)
    algo = BiCL(env, tc)
    hps = stack_hparams([HParams(c=0.0), HParams(c=10.0)])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(0), 2), hps)
    _, start = make_chunk(algo, 0)(runs, hps)
    start = np.asarray(start["t_reward"])
    chunk = make_chunk(algo, 10)
    curve = []
    for _ in range(chunks):
        runs, m = chunk(runs, hps)
        curve.append(np.asarray(m["t_reward"]))
        if done is not None and done(start, np.stack(curve)):
            break
    return start, np.stack(curve), m


def test_short_training_improves_t_reward():
    """A few hundred episodes of Bi-CL beat the untrained policies' decentralised return."""

    def improved(start, curve):
        return np.all(curve.max(axis=0) > start + 5.0)

    # up to 320 episodes; the best-so-far only grows, so stopping once both seeds improved
    # keeps the assertion's outcome (both seeds pass after the first 80 episodes, by 20+)
    start, curve, m = _short_run("route/N3_M3", 4, improved)
    assert improved(start, curve), (start, curve)
    assert np.all(np.isfinite(np.asarray(m["imitation_loss"])))


def test_graph_training_runs_with_qmix_upper_level():
    """On a graph task the upper level is Weighted QMIX over moves (central weights, by
    default); a short run stays finite."""
    _, curve, m = _short_run("graph/dense_3_5/0", 2)
    assert np.all(np.isfinite(curve))
    assert np.all(np.asarray(m["episode"]) == 160)
    for name in ("td_loss", "central_loss", "imitation_loss"):
        assert np.all(np.isfinite(np.asarray(m[name]))) and np.all(np.asarray(m[name]) > 0)


def test_run_batch_blocks_agree_and_a_run_ignores_its_sweep():
    """``run_batch``: all runs vmapped (-1) and one run at a time (1) compute the same
    training, up to float rounding between programs (after one iteration: rounding compounds
    over a run). In a vmapped block a run whose episodes ended early steps through masked
    no-ops, so it ends bit for bit where it ends among identical runs; and a sweep is
    reproducible bit for bit."""
    env = bicl.make("route/N3_M3", max_steps=20)
    cs = [0.0, 5.0, 10.0]
    keys = jax.random.split(jax.random.PRNGKey(0), 3)

    programs = {}
    # the top-speed margin clips the velocity, so past the top speed an actor's gradient is
    # 0: a rounding-sized difference in a pre-activation at the clip switches a sample's
    # gradient on or off, and after an iteration the two programs differ by more than
    # rounding (0.03 on single weights); the comparison up to rounding runs without it
    smooth = BiCLConfig(ddpg=dataclasses.replace(BiCLConfig().ddpg, velocity_margin=0.0))

    def train(run_batch, idx, chunks, cfg=None):
        if (run_batch, cfg) not in programs:  # one algorithm and chunk per setting
            tc = TrainConfig(
                n_envs=4, eval_every=4, eval_episodes=2, batch_size=16, buffer_size=256,
                warmup=32, run_batch=run_batch,
            )  # fmt: skip
            algo = BiCL(env, tc, cfg)
            programs[run_batch, cfg] = algo, make_chunk(algo, 1)
        algo, chunk = programs[run_batch, cfg]
        hps = stack_hparams([HParams(c=cs[i]) for i in idx])
        runs = init_runs(algo, keys[jnp.asarray(idx)], hps)
        for _ in range(chunks):
            runs, m = chunk(runs, hps)
        return jax.tree.map(np.asarray, algo.parameters(runs.algo)), np.asarray(m["t_reward"])

    def close(a, b, i, j):
        # rounding between two XLA programs after one iteration of 16 updates (16 actor steps):
        # up to about 2e-5 on single weights of the 128-wide networks, whose weights are of
        # order 1e-2; another run or c differs by far more (checked below)
        check = lambda x, y: np.testing.assert_allclose(x[i], y[j], rtol=1e-3, atol=1e-4)  # noqa: E731
        jax.tree.map(check, a, b)

    first, _ = train(1, [0, 1, 2, 1], 1, smooth)
    other, _ = train(-1, [0, 1, 2, 1], 1, smooth)
    for i in range(4):
        close(first, other, i, i)
    with pytest.raises(AssertionError):  # the tolerance still tells runs apart
        close(first, other, 0, 1)
    # run 0 among different runs (other episode lengths, other c) and among copies of itself
    mixed, t_mixed = train(-1, [0, 1, 2, 1], 3)
    same, t_same = train(-1, [0, 0, 0, 0], 3)
    jax.tree.map(lambda x, y: np.testing.assert_array_equal(x[0], y[0]), mixed, same)
    assert t_mixed[0] == t_same[0]
    again, _ = train(-1, [0, 1, 2, 1], 3)  # and a sweep is reproducible bit for bit
    jax.tree.map(np.testing.assert_array_equal, mixed, again)


def test_run_block_sizes(monkeypatch):
    from bicl.rl import trainer

    assert [trainer.run_block(rb, 5) for rb in (-1, 1, 2, 7)] == [5, 1, 2, 5]
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert trainer.run_block(0, 5) == 1
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert trainer.run_block(0, 5) == 5


def test_graph_upper_level_cuts_windows_at_exploration_by_default():
    """Bi-CL's graph upper level cuts its n-step windows at exploratory steps (the measured
    default, docs/quality.md); the QMIX baseline's learner does not; a window's cut is its
    steps' ``explored`` flags."""
    from bicl.algos.qmix import QMIXBaseline

    env = bicl.make("graph/dense_3_5/0")
    algo = BiCL(env, TrainConfig())
    assert algo.upper.cfg.cut_at_exploration and algo.upper.cfg.n_step == 5
    tr = algo._template(algo.upper.init(jax.random.PRNGKey(0)))
    seq = jax.tree.map(lambda x: jnp.stack([x] * 4)[None], tr)
    flags = jnp.asarray([[False, True, True, False]])
    got = algo.buffer.cut(seq.replace(extra=seq.extra.replace(explored=flags)))
    np.testing.assert_array_equal(np.asarray(got), np.asarray(flags))
    assert QMIXBaseline(env, TrainConfig()).buffer.cut is None


def test_held_exploration_follows_each_episodes_plan_through_the_loop():
    """With ``ddpg.hold_prob = 1`` (every block held at episode 0) every move the collection
    loop takes is its episode's planned velocity at that step: the loop hands ``act`` one key
    per episode, unchanged along it, and the step index."""
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.ddpg import DDPGConfig, hold_plan

    env = bicl.make("route/N3_M3")
    cfg = BiCLConfig(ddpg=DDPGConfig(hold_prob=1.0, hold_steps=3))
    algo = BiCL(env, TrainConfig(n_envs=4, batch_size=32, buffer_size=512, warmup=64), cfg)
    hp = HParams(c=10.0)
    loop = algo._loop(hp)
    assert loop.episodic and BiCL(env, TrainConfig())._loop(hp).episodic  # the defaults hold
    plain = BiCL(env, TrainConfig(), BiCLConfig(ddpg=DDPGConfig()))  # no holding: no episodes
    assert not plain._loop(hp).episodic
    carry = loop.init(algo.init(jax.random.PRNGKey(0), hp), jax.random.PRNGKey(1))
    keys = carry.episode_key
    assert len({tuple(k) for k in np.asarray(keys)}) == 4  # one key per episode
    body = jax.jit(loop.body)
    for t in range(5):
        pos = np.asarray(carry.env_state.pos)
        carry = body(carry)
        np.testing.assert_array_equal(np.asarray(carry.episode_key), np.asarray(keys))
        for e in range(4):
            _, value = hold_plan(keys[e], jnp.asarray(t), env.n_robots, 3, 1.0)
            want = np.clip(pos[e] + 3.0 * np.asarray(value), 0.0, env.params.length)
            np.testing.assert_allclose(np.asarray(carry.env_state.pos[e]), want, atol=1e-5)


def test_route_qmix_upper_level_moves_on_integer_speeds():
    """``upper = "qmix"`` on the route: QMIX over 7 velocity levels, the integer speeds -3..3;
    at episode 0 (epsilon 1) every level is drawn about equally often, and the loop's moves
    keep the all-at-0 start on the integer lattice."""
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.qmix import QMIX

    env = bicl.make("route/N3_M3")
    tc = TrainConfig(n_envs=4, batch_size=32, buffer_size=512, warmup=64)
    algo = BiCL(env, tc, BiCLConfig(upper="qmix"))
    # the upper level takes BiCLConfig.qmix, Weighted QMIX by default (its central Q* too)
    assert isinstance(algo.upper, QMIX) and algo.upper_losses == ("td_loss", "central_loss")
    codec = algo.upper.codec
    np.testing.assert_array_equal(
        np.asarray(codec.decode(env, None, jnp.arange(7))[0]), np.arange(-3.0, 4.0)
    )
    s = env.reset(jax.random.PRNGKey(0))
    assert bool(jnp.all(codec.mask(env, s))) and codec.mask(env, s).shape == (3, 7)
    us = algo.upper.init(jax.random.PRNGKey(0))
    keys = jax.random.split(jax.random.PRNGKey(1), 2000)
    # one compiled program (compile time dominates) instead of op-by-op vmapped dispatch
    explore = jax.jit(jax.vmap(lambda k: algo.upper.explore(us, s, k, jnp.zeros((), jnp.int32))))
    (x, y), _ = explore(keys)
    assert y is None
    counts = np.array([(np.asarray(x) == v).sum() for v in range(-3, 4)])
    assert counts.sum() == x.size and np.all(np.abs(counts / x.size - 1 / 7) < 0.02), counts
    hp = HParams(c=10.0)
    loop = algo._loop(hp)
    carry = loop.init(algo.init(jax.random.PRNGKey(0), hp), jax.random.PRNGKey(2))
    body = jax.jit(loop.body)
    for _ in range(6):
        carry = body(carry)
        pos = np.asarray(carry.env_state.pos)
        np.testing.assert_array_equal(pos, np.round(pos))


@pytest.mark.parametrize(
    ("name", "upper", "levels", "message"),
    [
        ("route/N3_M3", "foo", 7, "upper must be auto, actor_critic or qmix"),
        ("graph/dense_3_5/0", "actor_critic", 7, "needs continuous moves"),
        ("route/N3_M3", "qmix", 1, "velocity levels must be >= 2"),
    ],
)
def test_bad_upper_level_settings_raise(name, upper, levels, message):
    from bicl.algos.bicl import BiCLConfig

    with pytest.raises(ValueError, match=message):
        BiCL(bicl.make(name), TrainConfig(), BiCLConfig(upper=upper, velocity_levels=levels))


def _team_explorer(team_explore):
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.qmix import QMIXConfig

    env = bicl.make("graph/dense_3_10/2")
    qmix = QMIXConfig(
        hidden=(16,), mixer_embed=8, cut_at_exploration=True, team_explore=team_explore
    )
    upper = BiCL(env, TrainConfig(), BiCLConfig(qmix=qmix)).upper
    return env, upper, upper.init(jax.random.PRNGKey(0))


def _explored_options(upper, qs, state, episode, draws=4000):
    keys = jax.random.split(jax.random.PRNGKey(7), draws)
    _, rec = jax.jit(jax.vmap(lambda k: upper.explore(qs, state, k, jnp.int32(episode))))(keys)
    return np.asarray(rec.options)


def test_team_exploration_moves_robots_on_one_node_together():
    """``qmix.team_explore = 1`` at epsilon 1: every step is a joint one, so the three robots
    on the start node always take the same option, and that option is uniform over the node's
    valid moves (counted against ``move_mask``); off, they agree only by chance (1 / k^2)."""
    env, upper, qs = _team_explorer(1.0)
    state = env.reset(jax.random.PRNGKey(0))
    assert len(set(np.asarray(state.node).tolist())) == 1  # the preset starts on one node
    valid = np.flatnonzero(np.asarray(env.move_mask(state))[0])
    k, draws = len(valid), 4000
    opts = _explored_options(upper, qs, state, 0, draws)
    assert (opts == opts[:, :1]).all()
    counts = np.bincount(opts[:, 0], minlength=env.n_nodes)
    assert set(np.flatnonzero(counts)) <= set(valid.tolist())
    sd = np.sqrt(draws * (1 / k) * (1 - 1 / k))
    assert np.all(np.abs(counts[valid] - draws / k) < 5 * sd)

    _, off, qs0 = _team_explorer(0.0)
    independent = _explored_options(off, qs0, state, 0, draws)
    agree = (independent == independent[:, :1]).all(axis=1).mean()
    assert abs(agree - 1 / k**2) < 5 * np.sqrt((1 / k**2) / draws)


def test_team_exploration_rate_and_robots_apart():
    """At epsilon 1 and ``team_explore = 0.5`` half the steps are joint: robots on one node
    agree with probability 0.5 + 0.5 / k^2. Robots on different nodes each still draw
    uniformly over their own valid moves. Values outside [0, 1] are refused."""
    env, upper, qs = _team_explorer(0.5)
    state = env.reset(jax.random.PRNGKey(0))
    k, draws = int(np.asarray(env.move_mask(state))[0].sum()), 6000
    opts = _explored_options(upper, qs, state, 0, draws)
    p = 0.5 + 0.5 / k**2
    agree = (opts == opts[:, :1]).all(axis=1).mean()
    assert abs(agree - p) < 5 * np.sqrt(p * (1 - p) / draws)

    # three different nodes, each with a choice of moves (not the goal, where a robot stays)
    choice = [
        v
        for v in range(env.n_nodes)
        if np.asarray(env.move_mask(state.replace(node=jnp.full((3,), v, jnp.int32))))[0].sum() > 1
    ]
    apart = state.replace(node=jnp.asarray(choice[:3], jnp.int32))
    mask = np.asarray(env.move_mask(apart))
    opts = _explored_options(upper, qs, apart, 0, draws)
    for i in range(env.n_robots):
        valid = np.flatnonzero(mask[i])
        counts = np.bincount(opts[:, i], minlength=env.n_nodes)
        assert set(np.flatnonzero(counts)) <= set(valid.tolist())
        q = 1 / len(valid)
        assert np.all(np.abs(counts[valid] - draws * q) < 5 * np.sqrt(draws * q * (1 - q)))
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="team_explore must be in"):
            _team_explorer(bad)


@settings(max_examples=50, deadline=None)
@given(
    weighting=st.sampled_from(["none", "central", "optimistic"]),
    alpha=st.floats(0.01, 1.0),
    rows=st.lists(
        # float32 values without subnormals, which XLA on CPU flushes to zero
        st.tuples(*[st.floats(-5, 5, width=32, allow_subnormal=False)] * 3, st.booleans()),
        min_size=1,
        max_size=16,
    ),
)
def test_wqmix_weight_matches_a_plain_loop(weighting, alpha, rows):
    """Weighted QMIX's weights, sample by sample as Rashid et al. (2020) define them."""
    from bicl.learners.qmix import wqmix_weight

    q, y, qg, g = (np.asarray(c) for c in zip(*rows, strict=True))
    got = wqmix_weight(
        weighting, alpha, *(jnp.asarray(c, jnp.float32) for c in (q, y, qg)), jnp.asarray(g)
    )
    q, y, qg = (c.astype(np.float32) for c in (q, y, qg))
    want = []
    for qi, yi, qgi, gi in zip(q, y, qg, g, strict=True):
        if weighting == "none":
            want.append(1.0)
        elif weighting == "central":
            want.append(1.0 if (yi > qgi or gi) else alpha)
        else:
            want.append(1.0 if qi < yi else alpha)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want, np.float32), rtol=1e-6)


def _one_step_game(weighting, alpha, seeds=3, steps=800, batch=128):
    """Train the graph upper level on a one-step team game at graph 2's start (every robot on
    node 1, options node 0 / stay / node 4), joint options drawn uniformly: all three to
    node 0 pays 1, one or two of them there -1, none 0. Returns the greedy joint options and
    their payoffs, one per seed."""
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.qmix import QMIXConfig, QMIXRecord
    from bicl.rl.transition import Transition

    env = bicl.make("graph/dense_3_10/2")
    s0 = env.reset(jax.random.PRNGKey(0))
    valid = jnp.asarray(np.flatnonzero(np.asarray(env.move_mask(s0))[0]), jnp.int32)
    assert valid.tolist() == [0, 1, 4]
    cfg = QMIXConfig(
        hidden=(32,),
        mixer_embed=16,
        central_hidden=(64, 64),
        lr=5e-3,
        weighting=weighting,
        weight_alpha=alpha,
    )
    upper = BiCL(env, TrainConfig(), BiCLConfig(qmix=cfg)).upper
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), s0)
    ones = jnp.ones((batch,), bool)

    def payoff(a):
        k = jnp.sum(a == 0, axis=-1)
        return jnp.where(k == 3, 1.0, jnp.where(k > 0, -1.0, 0.0))

    def step(qs, k):
        a = valid[jax.random.randint(k, (batch, 3), 0, 3)]
        b = Transition(
            state=states,
            x=a,
            y=jnp.zeros_like(a),
            reward=payoff(a),
            next_state=states,
            terminated=ones,
            valid=ones,
            ended=ones,
            extra=QMIXRecord(options=a, explored=ones),
        )
        return upper.update(qs, b, k)[0], None

    def train(key):
        ki, ks = jax.random.split(key)
        qs, _ = jax.lax.scan(step, upper.init(ki), jax.random.split(ks, steps))
        g = upper.greedy_options(qs, s0)
        return g, payoff(g)

    g, pay = jax.jit(jax.vmap(train))(jax.random.split(jax.random.PRNGKey(1), seeds))
    return np.asarray(g), np.asarray(pay)


def test_weighted_qmix_finds_the_joint_move_plain_qmix_misses():
    """The monotonic mixer alone values each robot's node 0 by its average over teammates'
    options (mostly -1), so plain QMIX's greedy team never goes there together; with Weighted
    QMIX's optimistic weights (alpha 0.1, as Rashid et al. use on matrix games) the greedy
    team is the game's optimum (all to node 0, payoff 1 by brute force over the 27) on every
    seed. Plain QMIX stays at the no-coordination payoff 0, every robot off node 0."""
    best = max(
        (1.0 if k == 3 else -1.0 if k else 0.0)
        for k in (sum(o == 0 for o in a) for a in itertools.product([0, 1, 4], repeat=3))
    )
    g, pay = _one_step_game("none", 1.0)
    assert (pay == 0.0).all() and (g != 0).all(), g
    g, pay = _one_step_game("optimistic", 0.1)
    assert (pay == best).all() and (g == 0).all(), g


def test_weighted_qmix_settings_are_checked_and_plain_state_is_unchanged():
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.qmix import QMIXConfig

    env = bicl.make("graph/dense_3_10/2")
    for cfg, msg in (
        (QMIXConfig(weighting="centre"), "weighting must be one of"),
        (QMIXConfig(weighting="central", weight_alpha=0.0), "weight_alpha must be in"),
        (QMIXConfig(weight_alpha=1.5), "weight_alpha must be in"),
    ):
        with pytest.raises(ValueError, match=msg):
            BiCL(env, TrainConfig(), BiCLConfig(qmix=cfg))
    plain = BiCL(env, TrainConfig(), BiCLConfig(qmix=QMIXConfig())).upper.init(
        jax.random.PRNGKey(0)
    )
    weighted = BiCL(env, TrainConfig(), BiCLConfig(qmix=QMIXConfig(weighting="central")))
    cw = weighted.upper.init(jax.random.PRNGKey(0))
    assert plain.central is None and cw.central is not None
    # the agents and the mixer start as plain QMIX's do; the central Q* sees state + options
    same = jax.tree.map(lambda a, b: np.array_equal(a, b), plain.params, cw.params)
    assert all(jax.tree.leaves(same))
    kernel = cw.central["params"]["Dense_0"]["kernel"]
    assert kernel.shape[0] == env.state_dim + env.n_robots * weighted.upper.codec.n_options


def test_late_updates_start_at_their_episode_and_keep_the_run_before_it():
    """``ddpg.late_updates_per_step``: each lock-step step makes ``updates_per_step`` critic
    updates before ``late_from_episode`` and ``late_updates_per_step`` from it on (counted by
    the learner); before it the run is bit for bit the run without the setting; in a vmapped
    block each run follows its own episode count."""
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.ddpg import DDPGConfig

    env = bicl.make("route/N3_M3", max_steps=20)
    tc = TrainConfig(n_envs=4, batch_size=16, buffer_size=256, warmup=16)
    hp = HParams(c=10.0)

    def loop_of(**kw):
        cfg = BiCLConfig(ddpg=DDPGConfig(hidden=(16, 16), updates_per_step=2, **kw))
        algo = BiCL(env, tc, cfg)
        return algo, algo._loop(hp)

    plain_algo, plain = loop_of()
    _, late = loop_of(late_updates_per_step=5, late_from_episode=8)
    assert late.config.late_extra == 3 and plain.config.late_extra == 0
    state = plain_algo.init(jax.random.PRNGKey(0), hp)

    def steps(loop, carry, n, vmapped=False):
        if vmapped:
            body = jax.jit(jax.vmap(lambda c: loop.masked_body(c, "r"), axis_name="r"))
        else:
            body = jax.jit(loop.body)
        counts = []
        for _ in range(n):
            carry = body(carry)
            counts.append(np.asarray(carry.learner.upper.updates))
        return carry, np.diff(np.stack(counts), axis=0, prepend=0)

    # episode 4 < 8: the late setting changes nothing, bit for bit
    early = state.replace(episode=jnp.asarray(4))
    c_plain, d_plain = steps(plain, plain.init(early, jax.random.PRNGKey(1)), 8)
    c_late, d_late = steps(late, late.init(early, jax.random.PRNGKey(1)), 8)
    np.testing.assert_array_equal(d_plain, d_late)
    assert d_plain.tolist() == [0, 0, 0, 2, 2, 2, 2, 2]  # from the 16th transition on
    jax.tree.map(np.testing.assert_array_equal, c_plain.learner.upper, c_late.learner.upper)
    # from episode 8: five updates a step
    at = state.replace(episode=jnp.asarray(8))
    c_at, d_at = steps(late, late.init(at, jax.random.PRNGKey(1)), 8)
    assert d_at.tolist() == [0, 0, 0, 5, 5, 5, 5, 5]
    assert not np.allclose(
        np.asarray(jax.tree.leaves(c_at.learner.upper.critic)[0]),
        np.asarray(jax.tree.leaves(c_plain.learner.upper.critic)[0]),
    )
    # a vmapped block of one early and one late run: each as it would be alone
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), early, at)
    carries = jax.vmap(late.init)(both, jnp.stack([jax.random.PRNGKey(1)] * 2))
    c_both, d_both = steps(late, carries, 8, vmapped=True)
    np.testing.assert_array_equal(d_both[:, 0], d_late)
    np.testing.assert_array_equal(d_both[:, 1], d_at)
    for i, alone in enumerate((c_late, c_at)):
        jax.tree.map(
            lambda x, y, i=i: np.testing.assert_allclose(x[i], y, rtol=1e-4, atol=1e-6),
            c_both.learner.upper, alone.learner.upper,
        )  # fmt: skip


def test_late_updates_setting_is_checked():
    from bicl.algos.bicl import BiCLConfig
    from bicl.learners.ddpg import DDPGConfig

    env = bicl.make("route/N3_M3")
    for kw in ({"late_updates_per_step": -1}, {"late_from_episode": -5}):
        with pytest.raises(ValueError, match="late_updates_per_step and ddpg.late_from"):
            BiCL(env, TrainConfig(), BiCLConfig(ddpg=DDPGConfig(**kw)))
    # a late rate below the run's own would take updates away: refused, naming both rates
    late = BiCLConfig(ddpg=DDPGConfig(updates_per_step=16, late_updates_per_step=8))
    with pytest.raises(InvalidParamError, match=r"late_updates_per_step \(8\).*\(16\)"):
        BiCL(env, TrainConfig(), late)
    with pytest.raises(InvalidParamError, match=r"\(20\).*\(32\)"):
        ddpg = DDPGConfig(late_updates_per_step=20)
        BiCL(env, TrainConfig(updates_per_step=32), BiCLConfig(ddpg=ddpg))
    # equal to the run's rate: allowed (adds nothing)
    same = BiCLConfig(ddpg=DDPGConfig(updates_per_step=16, late_updates_per_step=16))
    BiCL(env, TrainConfig(), same)
