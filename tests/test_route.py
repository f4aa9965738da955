"""Route task (`docs/environments.md`): dynamics, utility vs a plain loop, guards, validation."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from route_reference import ref_utility  # tests/ is on sys.path

import bicl
from bicl.errors import BiclError, InvalidParamError, UnknownEnvError
from bicl.tasks.protocol import episode_over, step
from bicl.tasks.route.env import ROUTE_PRESETS, RouteState, make_route

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ---------------------------------------------------------------------------------------------
# jitted once, env passed as an argument (a pytree) so hypothesis examples reuse the compile

_utility = jax.jit(lambda env, s, x, y: env.utility(s, x, y))
_transition = jax.jit(lambda env, s, x: env.transition(s, x))
_guard_mask = jax.jit(lambda env, s, x: env.guard_mask(s, x))
_guard_factor = jax.jit(lambda env, s, x: env.guard_factor(s, x))
_step = jax.jit(step)


def _state(pos, t=0) -> RouteState:
    return RouteState(pos=jnp.asarray(pos, jnp.float32), t=jnp.asarray(t, jnp.int32))


N4 = bicl.make("route/N4_M4")
N3 = bicl.make("route/N3_M3")
N5S = bicl.make("route/N5_M4*")
#: N5_M4's layout observed by a sensing radius of 3 instead of the preset's ring network
N5R = bicl.make("route/N5_M4*", sensing_radius=3.0)


def positions(env, n):
    """Positions in [0, L], often exactly on zone ends, peaks, 0 or L (the boundary cases)."""
    p = env.params
    special = sorted({0.0, float(p.length), *np.asarray(p.zones)[:, :3].ravel().tolist()})
    one = st.one_of(
        st.sampled_from(special),
        st.floats(0.0, float(p.length), allow_nan=False),
    )
    return st.lists(one, min_size=n, max_size=n)


def velocities(env, n):
    v = float(env.params.v_max)
    one = st.one_of(st.sampled_from([-v, 0.0, v]), st.floats(-2 * v, 2 * v, allow_nan=False))
    return st.lists(one, min_size=n, max_size=n)


def guards(env, n):
    return st.lists(st.integers(0, env.n_guards - 1), min_size=n, max_size=n)


@st.composite
def route_case(draw, env):
    n = env.n_robots
    return draw(positions(env, n)), draw(velocities(env, n)), draw(guards(env, n))


# ---------------------------------------------------------------------------------------------
# utility


@SETTINGS
@given(st.data())
def test_utility_matches_plain_loop_on_presets(data):
    env = data.draw(st.sampled_from([N3, N4]))
    pos, x, y = data.draw(route_case(env))
    pos32 = np.asarray(pos, np.float32)
    got = float(_utility(env, _state(pos32), jnp.asarray(x, jnp.float32), jnp.asarray(y)))
    want = ref_utility(env, pos32.tolist(), np.float32(x).tolist(), y)
    assert got == pytest.approx(want, rel=1e-5, abs=1e-4)


@st.composite
def random_layout(draw):
    """A random route with 3 zones of arbitrary (possibly degenerate-sided) triangles."""
    # values on a 0.01 grid: realistic, and no float32 denormals (XLA flushes them to zero)
    # round, not int: int(2.01 * 100) is 200, which put a zone's peak before its start
    grid = lambda lo, hi: st.integers(round(lo * 100), round(hi * 100)).map(lambda v: v / 100)
    zones = []
    for _ in range(3):
        a = draw(grid(0.0, 25.0))
        b = a + draw(grid(0.5, 10.0))
        d = draw(st.one_of(st.sampled_from([a, b]), grid(a, b)))
        zones.append([a, d, b, draw(grid(0.0, 6.0))])
    beta = draw(grid(0.05, 0.95))
    v_max = draw(grid(0.5, 5.0))
    return make_route(n_robots=4, zones=zones, beta=beta, v_max=v_max, length=30.0)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(random_layout(), st.data())
def test_utility_matches_plain_loop_on_random_layouts(env, data):
    pos, x, y = data.draw(route_case(env))
    pos32 = np.asarray(pos, np.float32)
    got = float(_utility(env, _state(pos32), jnp.asarray(x, jnp.float32), jnp.asarray(y)))
    want = ref_utility(env, pos32.tolist(), np.float32(x).tolist(), y)
    assert got == pytest.approx(want, rel=1e-5, abs=1e-4)


def test_guarding_discounts_and_stacks_multiplicatively():
    env = make_route(n_robots=3, zones=[[0.0, 5.0, 10.0, 4.0]], beta=0.5, v_max=2.0, delta=0.0)
    s = _state([5.0, 5.0, 5.0])  # everyone at the peak: risk 4 each
    x = jnp.asarray([0.0, 1.0, 2.0])
    assert float(_utility(env, s, x, jnp.asarray([0, 0, 0]))) == pytest.approx(-12.0)
    # robot 0 stationary: alpha = 1 - beta = 0.5; robot 1 at half speed: alpha = 0.75
    assert float(_utility(env, s, x, jnp.asarray([1, 0, 0]))) == pytest.approx(-6.0)
    assert float(_utility(env, s, x, jnp.asarray([1, 1, 0]))) == pytest.approx(-12.0 * 0.375)
    # at full speed a guard has no effect (alpha = 1)
    assert float(_utility(env, s, x, jnp.asarray([0, 0, 1]))) == pytest.approx(-12.0)


def test_risk_is_taken_before_the_move():
    env = make_route(n_robots=1, zones=[[0.0, 5.0, 10.0, 4.0]], delta=0.0)
    s = _state([5.0])
    for v in (-3.0, 0.0, 3.0):  # the move changes nothing in this step's cost
        assert float(_utility(env, s, jnp.asarray([v]), jnp.asarray([0]))) == pytest.approx(-4.0)


# ---------------------------------------------------------------------------------------------
# alpha and guard feasibility


@SETTINGS
@given(st.data(), st.floats(0.01, 0.99))
def test_alpha_in_one_minus_beta_to_one(data, beta):
    env = bicl.make("route/N4_M4", beta=beta)
    pos, x, _ = data.draw(route_case(env))
    f = np.asarray(_guard_factor(env, _state(pos), jnp.asarray(x, jnp.float32)))
    assert np.all(f >= 1.0 - beta - 1e-6) and np.all(f <= 1.0 + 1e-6)


@SETTINGS
@given(route_case(N4))
def test_guard_mask_is_zone_membership(case):
    pos, x, _ = case
    pos32 = np.asarray(pos, np.float32)
    mask = np.asarray(_guard_mask(N4, _state(pos32), jnp.asarray(x, jnp.float32)))
    zones = np.asarray(N4.params.zones)
    assert mask.shape == (N4.n_robots, N4.n_guards) and mask[:, 0].all()
    for i, s in enumerate(pos32):
        for j, (a, _, b, _) in enumerate(zones):
            assert mask[i, j + 1] == (a <= s <= b)


@SETTINGS
@given(route_case(N4))
def test_guarding_outside_a_zone_has_no_effect(case):
    """An infeasible guard is never taken into account: it counts as no guard."""
    pos, x, y = case
    s, xj = _state(pos), jnp.asarray(x, jnp.float32)
    mask = np.asarray(_guard_mask(N4, s, xj))
    y = np.asarray(y)
    y_feasible = np.where(mask[np.arange(len(y)), y], y, 0)
    assert float(_utility(N4, s, xj, jnp.asarray(y))) == float(
        _utility(N4, s, xj, jnp.asarray(y_feasible))
    )


# ---------------------------------------------------------------------------------------------
# dynamics


def _rollout_positions(env, pos0, xs):
    def body(s, x):
        s = env.transition(s, x)
        return s, s.pos

    return jax.lax.scan(body, _state(pos0), xs)[1]


_rollout = jax.jit(_rollout_positions)


@SETTINGS
@given(
    positions(N4, 4),
    st.lists(velocities(N4, 4), min_size=1, max_size=20),
)
def test_positions_stay_in_route(pos0, xs):
    xs = np.asarray(xs, np.float32)
    xs = np.concatenate([xs, np.zeros((20 - len(xs), 4), np.float32)])  # fixed shape: one jit
    traj = np.asarray(_rollout(N4, jnp.asarray(pos0, jnp.float32), jnp.asarray(xs)))
    assert np.all(traj >= 0.0) and np.all(traj <= float(N4.params.length))


@SETTINGS
@given(positions(N4, 4), velocities(N4, 4))
def test_velocity_is_clipped_in_transition(pos, x):
    p = N4.params
    got = np.asarray(_transition(N4, _state(pos), jnp.asarray(x, jnp.float32)).pos)
    pos, x = np.float32(pos), np.float32(x)
    want = np.where(pos >= p.length, pos, np.clip(pos + np.clip(x, -p.v_max, p.v_max), 0, p.length))
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


@SETTINGS
@given(velocities(N4, 4), guards(N4, 4), st.integers(1, 3))
def test_arrived_robots_stay_and_accrue_nothing(x, y, n_arrived):
    # a zone that reaches the target, so an arrived robot would accrue risk if it counted
    zones = [[20.0, 30.0, 30.0, 3.0], [0.0, 5.0, 10.0, 2.0]]
    env = make_route(n_robots=4, zones=zones)
    L = float(env.params.length)
    pos = [L] * n_arrived + [25.0] * (4 - n_arrived)
    s, xj = _state(pos), jnp.asarray(x, jnp.float32)
    nxt = np.asarray(_transition(env, s, xj).pos)
    assert np.all(nxt[:n_arrived] == L)
    # with the arrived robots not guarding, U equals that of the team without them
    y_rest = np.asarray(y)
    y_rest[:n_arrived] = 0
    small = make_route(n_robots=4 - n_arrived, zones=zones)
    u_full = float(_utility(env, s, xj, jnp.asarray(y_rest)))
    u_small = float(
        _utility(small, _state(pos[n_arrived:]), xj[n_arrived:], jnp.asarray(y_rest[n_arrived:]))
    )
    assert u_full == pytest.approx(u_small, rel=1e-6)
    # an arrived robot guarding a zone that contains the target counts as stationary
    y_guard = y_rest.copy()
    y_guard[0] = 1
    u_guard = float(_utility(env, s, xj, jnp.asarray(y_guard)))
    want = ref_utility(env, pos, np.float32(x).tolist(), y_guard.tolist())
    assert u_guard == pytest.approx(want, rel=1e-5)


def test_all_arrived_accrues_nothing():
    env = make_route(n_robots=3, zones=[[20.0, 30.0, 30.0, 3.0]])
    s = _state([30.0, 30.0, 30.0])
    assert float(_utility(env, s, jnp.ones(3), jnp.asarray([1, 1, 1]))) == 0.0
    assert bool(env.done(s))


def test_delta_paid_while_any_robot_not_arrived():
    env = make_route(n_robots=3, zones=[[10.0, 12.0, 14.0, 3.0]], delta=1.5)
    x, y = jnp.zeros(3), jnp.zeros(3, jnp.int32)
    for pos, want in [
        ([0.0, 0.0, 0.0], -1.5),
        ([30.0, 30.0, 0.0], -1.5),
        ([30.0, 30.0, 29.9], -1.5),
        ([30.0, 30.0, 30.0], 0.0),
    ]:
        assert float(_utility(env, _state(pos), x, y)) == pytest.approx(want)


def test_goal_bonus_paid_once():
    env = make_route(n_robots=3, goal_bonus=7.0, delta=0.0, zones=[], max_steps=40)
    s = env.reset(jax.random.PRNGKey(0))
    x, y = jnp.full(3, 3.0), jnp.zeros(3, jnp.int32)
    rewards, terminated = [], []
    for _ in range(15):  # arrival after 10 steps; keep stepping past it
        out = _step(env, s, x, y)
        rewards.append(float(out.reward))
        terminated.append(bool(out.terminated))
        s = out.next_state
    assert rewards.count(7.0) == 1 and sum(rewards) == pytest.approx(7.0)
    assert rewards.index(7.0) == 9 and terminated.index(True) == 9


def test_goal_bonus_needs_the_whole_team():
    env = make_route(n_robots=2, goal_bonus=10.0, zones=[])
    a = _state([27.0, 10.0])
    b = _state([30.0, 13.0])
    assert float(env.goal_bonus(a, b)) == 0.0
    assert float(env.goal_bonus(_state([30.0, 27.0]), _state([30.0, 30.0]))) == 10.0


def test_truncation_at_horizon():
    env = make_route(n_robots=2, max_steps=5, zones=[])
    s = env.reset(jax.random.PRNGKey(0))
    for t in range(5):
        assert not bool(episode_over(env, s))
        out = _step(env, s, jnp.zeros(2), jnp.zeros(2, jnp.int32))
        s = out.next_state
        assert bool(out.truncated) == (t == 4)
    assert bool(episode_over(env, s)) and not bool(out.terminated)


def test_start_spread_and_reset():
    env = make_route(n_robots=5, start_spread=4.0)
    pos = np.asarray(jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 64)).pos)
    assert pos.min() >= 0.0 and pos.max() <= 4.0 and pos.std() > 0.5
    s0 = bicl.make("route/N4_M4").reset(jax.random.PRNGKey(3))
    assert np.all(np.asarray(s0.pos) == 0.0) and int(s0.t) == 0


# ---------------------------------------------------------------------------------------------
# observation


@SETTINGS
@given(positions(N5R, 5))
def test_observation_zeroes_unobserved_robots(pos):
    env = N5R
    s = _state(pos)
    nb = np.asarray(env.neighbours(s))
    obs = np.asarray(env.observe(s))
    n, r = env.n_robots, float(env.params.sensing_radius)
    assert obs.shape == (n, env.obs_dim) and not nb.diagonal().any()
    for i in range(n):
        for j in range(n):
            sees = i != j and abs(np.float32(pos[i]) - np.float32(pos[j])) <= r
            assert nb[i, j] == sees
            assert obs[i, 2 + n + j] == float(sees)  # mask
            if not sees:
                assert obs[i, 2 + j] == 0.0  # zeroed


N4Z = bicl.make("route/N4_M4")  # zone features on: the default
N4_PLAIN = bicl.make("route/N4_M4", zone_features=False)


@SETTINGS
@given(positions(N4Z, 4), st.integers(0, 59))
def test_zone_features_by_plain_loop(pos, t):
    """With ``zone_features`` each robot's observation ends with its own zone features and the
    global state holds every robot's before the clock; the rest is the plain observation."""
    env, plain = N4Z, N4_PLAIN
    s = _state(pos, t)
    obs, state = np.asarray(env.observe(s)), np.asarray(env.state_vector(s))
    n, m = env.n_robots, env.n_zones
    assert obs.shape == (n, env.obs_dim) == (n, plain.obs_dim + 2 * m)
    assert state.shape == (env.state_dim,) == (plain.state_dim + 2 * n * m,)
    np.testing.assert_array_equal(obs[:, : plain.obs_dim], np.asarray(plain.observe(s)))
    base = np.asarray(plain.state_vector(s))
    np.testing.assert_array_equal(state[: 2 * n], base[: 2 * n])
    assert state[env.time_feature] == base[plain.time_feature] == np.float32(t / 60)
    zones, length = np.asarray(env.params.zones, np.float64), float(env.params.length)
    for i in range(n):
        p = float(np.float32(pos[i]))
        for j, (a, d, b, _peak) in enumerate(zones):
            inside = a <= p <= b and p < length
            if not inside:
                risk = 0.0
            elif p <= d:
                risk = (p - a) / (d - a)
            else:
                risk = (b - p) / (b - d)
            for row in (
                obs[i, plain.obs_dim :],
                state[2 * n + 2 * m * i : 2 * n + 2 * m * (i + 1)],
            ):
                assert row[j] == float(inside)
                np.testing.assert_allclose(row[m + j], risk, atol=1e-5)


def test_zone_features_reach_the_networks():
    """The wider inputs are what the actors and the critic are built on, and a Bi-CL chunk
    trains on them to finite returns."""
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL
    from bicl.rl.trainer import init_runs, make_chunk, stack_hparams

    env = bicl.make("route/N3_M3")
    assert env.obs_dim == bicl.make("route/N3_M3", zone_features=False).obs_dim + 2 * 3
    algo = BiCL(env, TrainConfig(n_envs=2, eval_every=4, warmup=16))
    hps = stack_hparams([HParams(c=1.0)])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(0), 1), hps)
    runs, m = make_chunk(algo, 2)(runs, hps)
    assert np.isfinite(np.asarray(m["t_reward"])).all()
    widths = {
        leaf.shape[-2] for leaf in jax.tree.leaves(algo.parameters(runs.algo)) if leaf.ndim >= 2
    }
    assert env.obs_dim in widths  # actors (and imitation policies) read the observation
    assert env.state_dim + env.n_robots in widths  # the critic: state and every velocity


def test_fixed_comm_graph():
    g = [[0, 1, 0], [1, 0, 0], [0, 0, 0]]
    env = make_route(n_robots=3, comm_graph=g)
    nb = np.asarray(env.neighbours(_state([0.0, 20.0, 1.0])))
    assert nb.tolist() == [[False, True, False], [True, False, False], [False, False, False]]


# ---------------------------------------------------------------------------------------------
# jit / vmap consistency


def test_vmapped_step_equals_single_calls():
    env = N4
    key = jax.random.PRNGKey(4)
    kp, kx, ky = jax.random.split(key, 3)
    batch = 8
    pos = jax.random.uniform(kp, (batch, 4), maxval=30.0).at[0].set(30.0)
    xs = jax.random.uniform(kx, (batch, 4), minval=-4.0, maxval=4.0)
    ys = jax.random.randint(ky, (batch, 4), 0, env.n_guards)
    states = RouteState(pos=pos, t=jnp.zeros(batch, jnp.int32))
    batched = jax.jit(jax.vmap(lambda s, x, y: step(env, s, x, y)))(states, xs, ys)
    for b in range(batch):
        s = RouteState(pos=pos[b], t=jnp.zeros((), jnp.int32))
        one = (step if b == 0 else _step)(env, s, xs[b], ys[b])  # b = 0: eager
        assert float(one.reward) == pytest.approx(float(batched.reward[b]), rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(one.next_state.pos, batched.next_state.pos[b], rtol=1e-6)
        assert bool(one.terminated) == bool(batched.terminated[b])
    obs = jax.jit(jax.vmap(env.observe))(states)
    np.testing.assert_allclose(obs[3], env.observe(RouteState(pos=pos[3], t=jnp.int32(0))))


# ---------------------------------------------------------------------------------------------
# presets and errors


def test_presets_exist_and_alias():
    names = bicl.list_envs()
    for p in ROUTE_PRESETS:
        assert f"route/{p}" in names
    a, b = bicl.make("route/N5_M4*"), bicl.make("route/N5_M4s")
    np.testing.assert_array_equal(a.params.comm_graph, b.params.comm_graph)
    np.testing.assert_array_equal(a.params.zones, b.params.zones)
    full = bicl.make("route/N5_M4")
    # '*' = reduced sensing: one observed teammate each instead of two
    assert np.asarray(a.params.comm_graph).sum(1).tolist() == [1] * 5
    assert np.asarray(full.params.comm_graph).sum(1).tolist() == [2] * 5
    for name, (n, m) in {"N3_M3": (3, 3), "N4_M4": (4, 4), "N5_M4": (5, 4)}.items():
        env = bicl.make(f"route/{name}")
        assert (env.n_robots, env.n_zones) == (n, m)
        assert env.guard_options_bound >= 3  # zones overlap: guarding can cover two at once


def test_overrides_apply():
    env = bicl.make("route/N4_M4", v_max=2.0, n_robots=3, zones=[[10, 20, 30, 5.0]])
    assert env.n_robots == 3 and env.params.v_max == 2.0 and env.n_guards == 2
    # strings are never parsed as numbers (the command line's --set already gives JSON numbers)
    with pytest.raises(InvalidParamError, match="n_robots must be a number"):
        bicl.make("route/N4_M4", n_robots="3.0")


BAD = [
    ("route/N9_M9", {}, UnknownEnvError),
    ("nosuchfamily/x", {}, UnknownEnvError),
    ("", {}, UnknownEnvError),
    ("route/N4_M4", {"n_robots": 0}, InvalidParamError),
    ("route/N4_M4", {"n_robots": -2}, InvalidParamError),
    ("route/N4_M4", {"n_robots": 2.5}, InvalidParamError),
    ("route/N4_M4", {"n_robots": "2.5"}, InvalidParamError),
    ("route/N4_M4", {"n_robots": True}, InvalidParamError),
    ("route/N4_M4", {"v_max": 0.0}, InvalidParamError),
    ("route/N4_M4", {"v_max": -1.0}, InvalidParamError),
    ("route/N4_M4", {"v_max": math.nan}, InvalidParamError),
    ("route/N4_M4", {"v_max": "fast"}, InvalidParamError),
    ("route/N4_M4", {"beta": 0.0}, InvalidParamError),
    ("route/N4_M4", {"beta": 1.0}, InvalidParamError),
    ("route/N4_M4", {"beta": 1.5}, InvalidParamError),
    ("route/N4_M4", {"beta": -0.1}, InvalidParamError),
    ("route/N4_M4", {"zones": [[1, 2, 3]]}, InvalidParamError),
    ("route/N4_M4", {"zones": [[5, 4, 3, 1]]}, InvalidParamError),
    ("route/N4_M4", {"zones": [[1, 5, 3, 1]]}, InvalidParamError),
    ("route/N4_M4", {"zones": [[1, 2, 3, -1]]}, InvalidParamError),
    ("route/N4_M4", {"zones": [[1, 2, 3, math.inf]]}, InvalidParamError),
    ("route/N4_M4", {"zones": "abc"}, InvalidParamError),
    ("route/N4_M4", {"zones": [[1, 2], [3, 4, 5, 6]]}, InvalidParamError),
    ("route/N4_M4", {"speed": 2.0}, InvalidParamError),
    ("route/N4_M4", {"max_steps": 0}, InvalidParamError),
    ("route/N4_M4", {"length": -5}, InvalidParamError),
    ("route/N4_M4", {"comm_graph": [[0, 1]]}, InvalidParamError),
    ("route/N4_M4", {"zone_features": 1}, InvalidParamError),
    ("route/N4_M4", {"zone_features": "yes"}, InvalidParamError),
]


@pytest.mark.parametrize("name,overrides,err", BAD)
def test_bad_names_and_overrides_raise_clear_errors(name, overrides, err):
    with pytest.raises(err) as info:
        bicl.make(name, **overrides)
    assert isinstance(info.value, ValueError) and isinstance(info.value, BiclError)
    msg = str(info.value)
    assert msg and "\n" not in msg


# ---------------------------------------------------------------------------------------------
# shaping: the training reward's potential term telescopes, with phi = 0 at the goal


@jax.jit
def _recorded(env, s, over, x, y):
    from bicl.rl.transition import masked_step, record

    ms = masked_step(env, s, over, x, y)
    tr = record(env, s, x, y, ms, None, 0.995)
    return ms, tr


@SETTINGS
@given(
    seed=st.integers(0, 2**16),
    coef=st.floats(0.1, 2.0),
    slow=st.lists(st.floats(0.0, 2.0), min_size=12, max_size=12),
    horizon=st.sampled_from([12, 60]),
)
def test_shaped_discounted_return_is_unshaped_minus_start_potential(seed, coef, slow, horizon):
    """Σ γ^t (shaped − unshaped) = γ^T φ(s_T) − φ(s_0) with φ(s) = −coef Σ (L − s^i), which
    is 0 at the goal: an episode that ends there gains −φ(s_0) whenever it arrives. Each step
    is the progress term coef Σ (γ s' − s) plus the constant coef (1 − γ) n L."""
    gamma, n, length = 0.995, 3, 30.0
    env = make_route(n_robots=n, shaping_coef=coef, start_spread=2.0, max_steps=horizon)
    s = env.reset(jax.random.PRNGKey(seed))
    phi0 = -coef * float(np.sum(length - np.asarray(s.pos, np.float64)))
    rng = np.random.default_rng(seed)
    over, diff, t = jnp.zeros((), bool), 0.0, 0
    while not bool(over):
        v = slow[t] if t < len(slow) else 3.0
        x = jnp.asarray(rng.uniform(0.0, v, n), jnp.float32)
        ms, tr = _recorded(env, s, over, x, jnp.zeros(n, jnp.int32))
        shaped = float(tr.reward) / env.reward_scale
        pos, nxt = np.asarray(s.pos, np.float64), np.asarray(ms.out.next_state.pos, np.float64)
        want = coef * (gamma * nxt.sum() - pos.sum()) + coef * (1 - gamma) * n * length
        if bool(ms.out.terminated):  # the goal's potential is 0 either way
            assert np.all(nxt == length)
        assert shaped - float(ms.out.reward) == pytest.approx(want, rel=1e-4, abs=1e-3)
        diff += gamma**t * (shaped - float(ms.out.reward))
        s, over, t = ms.next_state, ms.over, t + 1
    togo = float(np.sum(length - np.asarray(s.pos, np.float64)))
    end = 0.0 if bool(ms.out.terminated) else -(gamma**t) * coef * togo
    assert diff == pytest.approx(end - phi0, rel=1e-4, abs=1e-3)
    if horizon == 60:  # 12 steps below 2 from below 2 cannot reach 30; the rest below 3 do
        assert bool(ms.out.terminated)
    else:
        assert not bool(ms.out.terminated) and togo > 0.0


def test_shaping_counts_the_potential_as_zero_at_a_terminal_state():
    """``bicl.tasks.protocol.shaping``: ``gamma phi(s') - phi(s)``, with ``phi(s') = 0`` when the
    step terminates, whatever ``s'`` is (the convention any task's potential gets)."""
    from bicl.tasks.protocol import shaping

    env = make_route(n_robots=2, shaping_coef=0.5, zones=[])
    s, s2 = _state([10.0, 4.0]), _state([12.0, 7.0])
    phi = lambda pos: -0.5 * sum(30.0 - p for p in pos)  # noqa: E731
    live = float(shaping(env, s, s2, jnp.asarray(False), 0.9))
    assert live == pytest.approx(0.9 * phi([12.0, 7.0]) - phi([10.0, 4.0]), rel=1e-6)
    ended = float(shaping(env, s, s2, jnp.asarray(True), 0.9))
    assert ended == pytest.approx(-phi([10.0, 4.0]), rel=1e-6)


def _gains_over_standing(env, speed: float, gamma: float = 0.995) -> list[float]:
    """For k = 1..n: the discounted (unshaped) return of the first ``k`` robots driving at
    ``speed`` with the exact optimal guards while the rest stand at the start, minus that of
    the whole team standing there; both over 2000 steps (the time limit lifted; the rest of
    either return is below 0.01)."""
    from bicl.solvers.lower_level import solve_guards

    env = env.replace(params=env.params.replace(max_steps=10**6))

    @jax.jit
    @jax.vmap
    def ret(x):
        def body(carry, t):
            s, total, over = carry
            out = step(env, s, x, solve_guards(env, s, x))
            total = total + jnp.where(over, 0.0, gamma**t * out.reward)
            return (out.next_state, total, over | out.terminated), None

        s0 = env.reset(jax.random.PRNGKey(0))
        (_, total, _), _ = jax.lax.scan(body, (s0, 0.0, False), jnp.arange(2000.0))
        return total

    n = env.n_robots
    xs = jnp.where(jnp.arange(n)[None, :] < jnp.arange(n + 1)[:, None], speed, 0.0)
    r = np.asarray(ret(xs), np.float64)  # r[0]: everyone standing
    return list(r[1:] - r[0])


@pytest.mark.parametrize("name", ["route/N3_M3", "route/N4_M4", "route/N5_M4"])
def test_a_team_standing_at_the_start_is_an_equilibrium_short_of_the_whole_team(name):
    """Against a team standing at the start, any group of robots short of the whole team that
    drives through the zones (at 1, 2 or 3, best guards) loses; only the whole team gains by
    going (docs/quality.md: why seeds can stand). Potential shaping leaves these differences
    unchanged (the test above)."""
    env = bicl.make(name)
    n = env.n_robots
    for speed in (1.0, 2.0, 3.0):
        gains = _gains_over_standing(env, speed)
        assert len(gains) == n and max(gains[:-1]) < -5.0
        assert gains[-1] > 30.0
