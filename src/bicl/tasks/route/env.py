"""Route traversal (paper §V-A, `docs/environments.md`): velocity moves, adversary guards.

Robots travel a 1-D route ``[0, length]``. Adversary ``j`` has an impact zone
``[start_j, end_j]`` with a triangular risk profile peaking at ``peak_pos_j`` with value
``peak_j``. Guarding ``j`` (guard index ``j``, 1-based; 0 = none) is feasible while the robot is in
the zone and discounts adversary ``j``'s cost to *every* robot by
``alpha = 1 - beta * (v_max - |x|) / v_max`` (stacking multiplicatively over guards):

    U = - sum_i sum_j [prod_k alpha^{k,j}] c_j(s^i) - delta

The paper writes ``x^k`` where we write ``|x^k|``: with negative velocities its form would make
alpha exceed 1 or go negative. Risk is taken at the position before the move; robots that have
arrived stay at ``length``, accrue no cost and count as stationary (speed 0) when they guard.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from bicl.errors import InvalidParamError, UnknownEnvError
from bicl.tasks.observation import comm_network, paper_neighbours, with_observation
from bicl.tasks.params import INT32_MAX, flag, integer, matrix, number
from bicl.tasks.protocol import ContinuousMoves, Environment, ExactSpace
from bicl.tasks.registry import register


@struct.dataclass
class RouteParams:
    """Route task parameters. Static fields fix shapes; the rest are pytree leaves."""

    n_robots: int = struct.field(pytree_node=False)
    max_steps: int = struct.field(pytree_node=False)
    guard_bound: int = struct.field(pytree_node=False)  # 1 + deepest zone overlap
    reward_scale: float = struct.field(pytree_node=False)
    zone_features: bool = struct.field(pytree_node=False)
    length: float
    v_max: float
    beta: float
    delta: float
    goal_bonus: float
    start_spread: float
    shaping_coef: float
    sensing_radius: float
    zones: jax.Array  # float[m, 4]: start, peak position, end, peak value
    comm_graph: jax.Array | None  # bool[n, n] fixed graph; None = sensing radius


@struct.dataclass
class RouteState:
    pos: jax.Array  # float[n]
    t: jax.Array  # int32 step counter


def zone_risk(pos: jax.Array, zones: jax.Array) -> jax.Array:
    """float[..., m]: triangular risk ``c_j(pos)`` of each zone (zero outside ``[start, end]``)."""
    a, d, b, peak = (zones[:, k] for k in range(4))
    p = pos[..., None]
    left = peak * (p - a) / jnp.where(d > a, d - a, 1.0)
    right = peak * (b - p) / jnp.where(b > d, b - d, 1.0)
    rising = jnp.where(d > a, left, peak)  # degenerate side: vertical edge
    falling = jnp.where(b > d, right, peak)
    val = jnp.where(p <= d, rising, falling)
    return jnp.where((p >= a) & (p <= b), val, 0.0)


def overlap_depth(zones: np.ndarray, length: float) -> int:
    """Largest number of zones that contain one point of ``[0, length]`` (inclusive ends)."""
    if len(zones) == 0:
        return 0
    starts, ends = zones[:, 0], zones[:, 2]
    pts = np.clip(np.concatenate([starts, [0.0, length]]), 0.0, length)
    return int(max(np.sum((starts <= p) & (p <= ends)) for p in pts))


#: constant speeds the naive team searches over: v_max * k / NAIVE_SPEED_LEVELS, k = 1..
NAIVE_SPEED_LEVELS = 30


class RouteEnv(Environment):
    """The route traversal task. Build it with :func:`make_route` or ``bicl.make``."""

    params: RouteParams

    @property
    def n_robots(self) -> int:
        return self.params.n_robots

    @property
    def n_zones(self) -> int:
        return int(self.params.zones.shape[0])

    @property
    def n_guards(self) -> int:
        return self.n_zones + 1

    @property
    def guard_options_bound(self) -> int:
        return self.params.guard_bound

    @property
    def move_space(self) -> ContinuousMoves:
        return ContinuousMoves(low=-self.params.v_max, high=self.params.v_max)

    @property
    def max_steps(self) -> int:
        return self.params.max_steps

    @property
    def obs_dim(self) -> int:
        return 2 + 2 * self.n_robots + (2 * self.n_zones if self.params.zone_features else 0)

    @property
    def state_dim(self) -> int:
        zones = 2 * self.n_robots * self.n_zones if self.params.zone_features else 0
        return 2 * self.n_robots + zones + 1

    @property
    def time_feature(self) -> int:
        return self.state_dim - 1

    @property
    def reward_scale(self) -> float:
        return self.params.reward_scale

    def reset(self, key: jax.Array) -> RouteState:
        p = self.params
        pos = jax.random.uniform(key, (p.n_robots,), minval=0.0, maxval=1.0) * p.start_spread
        return RouteState(pos=jnp.clip(pos, 0.0, p.length), t=jnp.zeros((), jnp.int32))

    def arrived(self, state: RouteState) -> jax.Array:
        return state.pos >= self.params.length

    def transition(self, state: RouteState, x: jax.Array) -> RouteState:
        p = self.params
        v = jnp.clip(x, -p.v_max, p.v_max)
        moved = jnp.clip(state.pos + v, 0.0, p.length)
        pos = jnp.where(self.arrived(state), state.pos, moved)
        return RouteState(pos=pos, t=state.t + 1)

    def guard_factor(self, state: RouteState, x: jax.Array) -> jax.Array:
        """float[n]: alpha a robot applies to the zone it guards (arrived robots: speed 0)."""
        p = self.params
        speed = jnp.where(self.arrived(state), 0.0, jnp.abs(jnp.clip(x, -p.v_max, p.v_max)))
        return 1.0 - p.beta * (p.v_max - speed) / p.v_max

    def guard_mask(self, state: RouteState, x: jax.Array) -> jax.Array:
        z = self.params.zones
        inside = (state.pos[:, None] >= z[None, :, 0]) & (state.pos[:, None] <= z[None, :, 2])
        return jnp.concatenate([jnp.ones((self.n_robots, 1), bool), inside], axis=1)

    def utility(self, state: RouteState, x: jax.Array, y: jax.Array) -> jax.Array:
        p = self.params
        arrived = self.arrived(state)
        risk = zone_risk(state.pos, p.zones) * (~arrived)[:, None]  # [n, m]
        feasible = self.guard_mask(state, x)[:, 1:]
        guards = (y[:, None] == jnp.arange(1, self.n_guards)[None, :]) & feasible  # [n, m]
        f = self.guard_factor(state, x)
        discount = jnp.prod(jnp.where(guards, f[:, None], 1.0), axis=0)  # [m]
        cost = jnp.sum(risk.sum(axis=0) * discount)
        return -cost - p.delta * (~jnp.all(arrived))

    def guard_value_bound(
        self, state: RouteState, x: jax.Array
    ) -> tuple[jax.Array, jax.Array] | None:
        """An upper bound on the best guards' utility, and whether it is that maximum.

        Robot ``i`` guarding one zone of its choice (``guard_mask``) while every teammate
        guards all the zones it may at once is a relaxation (a guard only multiplies a zone's
        cost by a factor, counted here at most 1); the least of these over ``i`` is the bound.
        When at most one robot has two zones or more to choose from, everyone else guards its
        one zone (never worse than none), so enumerating that robot's guards alone (through
        ``utility``, as the exact solver does) gives the maximum. None (no bound) for a
        subclass with a utility of its own, which this bound knows nothing of."""
        if type(self).utility is not RouteEnv.utility:
            return None
        p = self.params
        arrived = self.arrived(state)
        total = jnp.sum(zone_risk(state.pos, p.zones) * (~arrived)[:, None], axis=0)  # [m]
        may = self.guard_mask(state, x)[:, 1:]
        n_opt = jnp.sum(may, axis=1)
        g = jnp.where(may, jnp.minimum(self.guard_factor(state, x), 1.0)[:, None], 1.0)
        # others[i, z]: zone z's discount by every teammate of i guarding all it may
        eye = jnp.eye(self.n_robots, dtype=bool)[:, :, None]
        others = jnp.prod(jnp.where(eye, 1.0, g[None]), axis=1)
        gain = jnp.max(jnp.where(may, total * others * (1.0 - g), 0.0), axis=1)
        relaxed = jnp.min(gain - jnp.sum(total * others, axis=1)) - p.delta * (~jnp.all(arrived))
        relaxed += 1e-5 * jnp.maximum(1.0, jnp.abs(relaxed))  # rounding must not cut below
        chooser = jnp.argmax(n_opt)
        y0 = jnp.where(n_opt == 1, jnp.argmax(may, axis=1) + 1, 0)
        ys = jax.vmap(lambda j: y0.at[chooser].set(j))(jnp.arange(self.n_guards))
        best = jnp.max(jax.vmap(lambda y: self.utility(state, x, y))(ys))
        exact = jnp.sum(n_opt >= 2) <= 1
        return jnp.where(exact, best, relaxed), exact

    def truncated(self, state: RouteState) -> jax.Array:
        return state.t >= self.params.max_steps

    def goal_bonus(self, state: RouteState, next_state: RouteState) -> jax.Array:
        newly = self.done(next_state) & ~self.done(state)
        return self.params.goal_bonus * newly

    def neighbours(self, state: RouteState) -> jax.Array:
        p = self.params
        if p.comm_graph is not None:
            adj = p.comm_graph
        else:
            adj = jnp.abs(state.pos[:, None] - state.pos[None, :]) <= p.sensing_radius
        return adj & ~jnp.eye(self.n_robots, dtype=bool)

    def zone_view(self, state: RouteState) -> jax.Array:
        """float[n, 2m]: each robot's zone features, ``[inside_j..., risk_j / peak_j...]``
        (0 for an arrived robot). With ``zone_features`` they are in the observations and the
        global state: the kinks of the risk and the guard's feasibility at the zones' ends
        are then inputs rather than something the networks must carve out of positions."""
        p = self.params
        active = (~self.arrived(state))[:, None]
        inside = self.guard_mask(state, jnp.zeros(self.n_robots))[:, 1:] & active
        peak = jnp.where(p.zones[:, 3] > 0, p.zones[:, 3], 1.0)
        risk = zone_risk(state.pos, p.zones) / peak * active
        return jnp.concatenate([inside.astype(jnp.float32), risk], axis=1)

    def observe(self, state: RouteState) -> jax.Array:
        p = self.params
        nb = self.neighbours(state)
        rel = state.pos / p.length
        own = jnp.stack([rel, self.arrived(state).astype(jnp.float32)], axis=1)
        seen = jnp.where(nb, rel[None, :], 0.0)
        parts = [own, seen, nb.astype(jnp.float32)]
        if p.zone_features:
            parts.append(self.zone_view(state))  # the robot's own; the zones are on its map
        return jnp.concatenate(parts, axis=1)

    def state_vector(self, state: RouteState) -> jax.Array:
        p = self.params
        parts = [state.pos / p.length, self.arrived(state).astype(jnp.float32)]
        if p.zone_features:
            parts.append(self.zone_view(state).reshape(-1))
        # the clock stays last: time_feature is state_dim - 1
        parts.append((state.t / p.max_steps)[None].astype(jnp.float32))
        return jnp.concatenate(parts)

    @property
    def n_naive_options(self) -> int:
        return NAIVE_SPEED_LEVELS

    def naive_moves(self, state: RouteState, option: jax.Array) -> jax.Array:
        """Every robot at one constant speed ``v_max * (option + 1) / NAIVE_SPEED_LEVELS``."""
        speed = self.params.v_max * (option + 1) / NAIVE_SPEED_LEVELS
        return jnp.full((self.n_robots,), speed, jnp.float32)

    def potential(self, state: RouteState) -> jax.Array:
        """``phi(s) = -shaping_coef * sum_i (L - s^i)``: minus the distance still to go, 0 at
        the goal (as the graph task's), so ``F = shaping_coef * sum_i (gamma s'^i - s^i)`` plus
        the constant ``shaping_coef (1 - gamma) n L`` (`docs/environments.md`)."""
        return -self.params.shaping_coef * jnp.sum(self.params.length - state.pos)

    def exact_space(self) -> ExactSpace:
        """Integer velocities ``0..floor(v_max)`` from the all-at-0 start: positions stay on
        the lattice ``{0, 1, .., ceil(L) - 1, L}`` (``docs/optimum.md``)."""
        p = self.params
        if float(p.start_spread) != 0.0:
            raise InvalidParamError(
                "the exact optimum needs the all-at-0 start (start_spread = 0), "
                f"got start_spread = {float(p.start_spread)}"
            )
        length = float(p.length)
        vals = np.append(np.arange(math.ceil(length), dtype=np.float64), length)
        n_vel = int(math.floor(float(p.v_max) + 1e-9)) + 1
        last = len(vals) - 1
        cand = np.broadcast_to(np.arange(n_vel, dtype=np.float32), (len(vals), n_vel)).copy()
        ok = np.ones((len(vals), n_vel), bool)
        ok[last, 1:] = False  # an arrived robot stays and guards at speed 0 whatever it is told
        values = jnp.asarray(vals, jnp.float32)
        s0 = self.reset(jax.random.PRNGKey(0))

        def make_state(idx):
            return s0.replace(pos=values[idx])

        def local_index(state):
            return jnp.where(state.pos >= length, last, jnp.round(state.pos)).astype(jnp.int32)

        label = f"integer velocities 0..{n_vel - 1}"
        return ExactSpace(vals, cand, ok, make_state, local_index, label)

    def exact_guard_env(self) -> Environment:
        """:class:`DominantGuardsRoute` over the same parameters (a subclass keeps its own)."""
        return DominantGuardsRoute(params=self.params) if type(self) is RouteEnv else self

    def dynamics_only(self) -> RouteEnv:
        """Observation parameters cleared: the instance's key for its exact optimum."""
        params = self.params.replace(sensing_radius=math.inf, comm_graph=None, zone_features=False)
        return self.replace(params=params)


class DominantGuardsRoute(RouteEnv):
    """The route task with only the guards an optimal lower level (``c = 0``) needs.

    A guard of zone ``j`` by robot ``k`` changes ``utility`` only if some robot that has not
    arrived is at risk in ``j`` (``C_j > 0``) and ``k``'s factor is below 1 (not at full speed);
    call such a guard relevant. Since ``0 < beta < 1``, a relevant guard multiplies a positive
    cost by ``alpha < 1``, so it is never worse than no guard. Here a robot's feasible options
    are its relevant guards, or "none" alone when it has none: every joint guard of the task
    has a twin here that is at least as good (irrelevant guards dropped, "none" replaced by any
    relevant guard), so the maximum over guards is unchanged, while a robot in one zone has
    one option instead of two and one in two zones two instead of three.
    """

    def guard_mask(self, state, x):
        mask = super().guard_mask(state, x)
        p = self.params
        risk = zone_risk(state.pos, p.zones) * (~self.arrived(state))[:, None]  # [n, m]
        slow = self.guard_factor(state, x) < 1.0  # [n]
        relevant = mask[:, 1:] & (risk.sum(axis=0) > 0)[None, :] & slow[:, None]
        return jnp.concatenate([~jnp.any(relevant, axis=1, keepdims=True), relevant], axis=1)

    def reference_env(self, seed: int = 0):
        """None: the NumPy reference steps the plain route task, whose guards differ."""
        return None


# --------------------------------------------------------------------------------------------
# construction and validation

ROUTE_DEFAULTS: dict[str, Any] = dict(
    n_robots=3,
    length=30.0,
    v_max=3.0,
    beta=0.6,
    delta=1.0,
    goal_bonus=10.0,
    start_spread=0.0,
    shaping_coef=0.2,
    sensing_radius=math.inf,
    zones=[[4.0, 9.0, 14.0, 2.5], [10.0, 15.0, 20.0, 2.5], [16.0, 21.0, 26.0, 2.5]],
    comm_graph=None,
    comm_neighbours=None,
    max_steps=60,
    reward_scale=1.0 / 20.0,
    zone_features=True,
)


def make_route(**overrides: Any) -> RouteEnv:
    """Build a route environment from ``ROUTE_DEFAULTS`` updated by ``overrides`` (validated).

    Every parameter goes through a validator of :mod:`bicl.tasks.params`; any problem raises
    :class:`InvalidParamError` with a one-line message naming the parameter.
    """
    unknown = sorted(set(overrides) - set(ROUTE_DEFAULTS))
    if unknown:
        raise InvalidParamError(
            f"unknown route parameter {unknown[0]!r}; known: {', '.join(sorted(ROUTE_DEFAULTS))}"
        )
    cfg = {**ROUTE_DEFAULTS, **overrides}
    n = integer("n_robots", cfg["n_robots"], low=1, high=INT32_MAX)
    max_steps = integer("max_steps", cfg["max_steps"], low=1, high=INT32_MAX)
    length = number("length", cfg["length"], low=0.0, low_inclusive=False)
    v_max = number("v_max", cfg["v_max"], low=0.0, low_inclusive=False)
    beta = number("beta", cfg["beta"], low=0.0, high=1.0, low_inclusive=False, high_inclusive=False)
    delta, bonus = number("delta", cfg["delta"]), number("goal_bonus", cfg["goal_bonus"])
    spread = number(
        "start_spread", cfg["start_spread"], low=0.0, high=length, what=f"in [0, length = {length}]"
    )
    # infinity is meaningful here: every robot senses every other (the default)
    radius = number("sensing_radius", cfg["sensing_radius"], low=0.0, allow_inf=True)
    zones = matrix(
        "zones",
        cfg["zones"],
        (None, 4),
        what="a list of [start, peak position, end, peak value] rows",
    )
    for j, (a, d, b, peak) in enumerate(zones):
        if not (a < b and a <= d <= b):
            raise InvalidParamError(
                f"zones[{j}] must satisfy start < end and start <= peak position <= end, "
                f"got {zones[j].tolist()}"
            )
        if peak < 0:
            raise InvalidParamError(f"zones[{j}] peak value must be >= 0, got {peak}")
    graph = comm_network(cfg, set(overrides), n, "sensing_radius", InvalidParamError)
    if graph is not None:  # None: neighbours within sensing_radius
        graph = jnp.asarray(graph)
    params = RouteParams(
        n_robots=n,
        max_steps=max_steps,
        guard_bound=1 + overlap_depth(zones, length),
        reward_scale=number("reward_scale", cfg["reward_scale"], low=0.0, low_inclusive=False),
        zone_features=flag("zone_features", cfg["zone_features"]),
        length=length,
        v_max=v_max,
        beta=beta,
        delta=delta,
        goal_bonus=bonus,
        start_spread=spread,
        shaping_coef=number("shaping_coef", cfg["shaping_coef"]),
        sensing_radius=radius,
        zones=jnp.asarray(zones, jnp.float32),
        comm_graph=graph,
    )
    return RouteEnv(params=params)


# --------------------------------------------------------------------------------------------
# frozen presets. Zones overlap pairwise so that a slow robot guarding an overlap protects the
# team in two zones at once. Risk peaks are chosen so that (with delta = 1, horizon 60) staying
# at the start is clearly worse than crossing, and crossing with good guards clearly beats
# crossing without: on N5_M4 no-guard -49.75 vs constant-speed greedy guards -32.8, stay -60.

_M3 = [[4.0, 9.0, 14.0, 2.5], [10.0, 15.0, 20.0, 2.5], [16.0, 21.0, 26.0, 2.5]]
_M4 = [
    [3.0, 7.0, 11.0, 1.5],
    [8.0, 13.0, 18.0, 2.0],
    [15.0, 19.0, 23.0, 1.5],
    [20.0, 25.0, 29.0, 2.0],
]

# Large teams (Bi-CL at scale; the lower level needs solve_guards(method="auto") there). Peaks
# are scaled by 5/n so the team-wide risk matches N5_M4: no guard -49.75 (N10) / -52.5 (N20),
# constant-speed greedy guards -16.1 / -5.8, staying -60. Overlap depth stays 2 (guard bound 3).
_M6 = [
    [2.0, 5.0, 8.0, 1.5],
    [6.0, 9.0, 12.0, 2.0],
    [10.0, 13.0, 16.0, 1.5],
    [14.0, 17.0, 20.0, 2.0],
    [18.0, 21.0, 24.0, 1.5],
    [22.0, 25.0, 28.0, 2.0],
]


def _scaled(zones: list[list[float]], factor: float) -> list[list[float]]:
    return [[a, d, b, peak * factor] for a, d, b, peak in zones]


# Presets raise progress shaping to 1.0 (the authors' 0.2 is the library default): with 0.2,
# 3 of 4 Bi-CL seeds on N3_M3 stayed at the start (-60) for 1000 episodes; with 1.0, 4 of 4 crossed.
# Shaping is potential-based and only changes the training signal, never a reported return.
_PRESET_COMMON: dict[str, Any] = dict(shaping_coef=1.0)

# The paper presets observe through a fixed ring network (`bicl.tasks.observation`): each robot
# receives the states of its next ``comm_neighbours`` teammates, half the team rounded down, and
# N5_M4* ("reduced sensing") one teammate instead of two. The large teams keep a sensing radius.
# An observation parameter given by the user replaces the preset's model (``with_observation``).
ROUTE_PRESETS: dict[str, dict[str, Any]] = {
    "N3_M3": dict(n_robots=3, zones=_M3, comm_neighbours=paper_neighbours(3)),
    "N4_M4": dict(n_robots=4, zones=_M4, comm_neighbours=paper_neighbours(4)),
    "N5_M4": dict(n_robots=5, zones=_M4, comm_neighbours=paper_neighbours(5)),
    "N5_M4*": dict(n_robots=5, zones=_M4, comm_neighbours=1),
    "N10_M4": dict(n_robots=10, zones=_scaled(_M4, 0.5), sensing_radius=8.0),
    "N20_M6": dict(n_robots=20, zones=_scaled(_M6, 0.25), sensing_radius=8.0),
}
ROUTE_ALIASES = {"N5_M4s": "N5_M4*", "N5_M4_star": "N5_M4*"}


def _route_factory(preset: str | None, **overrides: Any) -> RouteEnv:
    if preset is None:
        return make_route(**overrides)
    key = ROUTE_ALIASES.get(preset, preset)
    if key not in ROUTE_PRESETS:
        names = ", ".join(f"route/{k}" for k in ROUTE_PRESETS)
        raise UnknownEnvError(f"unknown route preset {preset!r}; presets: {names}")
    preset = {**_PRESET_COMMON, **ROUTE_PRESETS[key]}
    n = overrides.get("n_robots")
    if isinstance(n, int) and not isinstance(n, bool) and n >= 1 and "comm_neighbours" in preset:
        # another team size keeps the preset's neighbour count, capped at the teammates there
        preset["comm_neighbours"] = min(preset["comm_neighbours"], n - 1)
    return make_route(**with_observation(preset, overrides, "sensing_radius"))


def _route_names() -> list[str]:
    return [f"route/{k}" for k in ROUTE_PRESETS]


register("route", _route_factory, _route_names)
