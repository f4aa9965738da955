"""The best plan a decentralised, memoryless team can play: the optimum under local observation.

The start state and the dynamics are deterministic, so a team of memoryless policies (robot
``i`` moves by ``pi^i(o^i)`` and guards by ``eta^i(o^i, x^i, x^{N_i})``) plays exactly one plan.
A plan is playable by *some* such team iff it is **executable**
(``bicl.analysis.compare.executability``):
whenever robot ``i`` sees the same observation twice, the plan gives it the same move, and the
same guard whenever its guard input repeats. The best executable plan is therefore the best any
decentralised policy of these inputs can score, and ``optimum - best_executable`` is the part of
the optimality gap that the observation model costs (`docs/quality.md`, "What the observation
costs"); the rest is the learner's.

:func:`best_executable` finds it by depth-first branch and bound over plans, on the exact
optimum's action set (``ExactSolvable``; route: integer velocities, so there it is the
best executable plan over that lattice):

* a node is a joint state with robot identities, the return so far and, per robot, what its
  policy is committed to at every observation seen so far;
* a child is a joint move and a joint guard consistent with those commitments; a guard is
  judged by its effect, so "no guard" also stands for every guard that changes nothing this
  step (infeasible in ``guard_mask``, or irrelevant: not feasible in ``exact_guard_env``), and
  a policy's committed guard stays compatible with steps where it has no effect;
* a robot that has arrived has no move to commit (every move leaves it where it is);
* the bound of a child is its return so far plus the unconstrained optimum's ``V_h`` of its
  state (``bicl.analysis.optimum.optimum_with_values``), which no executable plan can beat;
  children are
  searched best bound first, and a child whose bound does not exceed the best plan found is cut.

The search is exact when it finishes. With ``max_nodes`` reached (and a first plan found) it
stops and reports the best plan found (a lower bound) and the largest bound left open (an upper
bound).
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bicl.analysis.optimum import optimum_with_values
from bicl.errors import InvalidParamError
from bicl.rl.features import guard_inputs
from bicl.tasks.protocol import Environment, exact_guard_env, exact_space, step

__all__ = ["ExecutableResult", "best_executable"]

#: default node budget of the search (expanded joint states)
MAX_NODES = 200_000
_EPS = 1e-6  # return differences below this are float32 rounding, not a better plan
_CACHE_STATES = 4096  # expanded states whose children are kept (depth-first revisits them)


@dataclasses.dataclass(frozen=True)
class ExecutableResult:
    """Best executable plan (see the module docstring) beside the unconstrained optimum."""

    team_return: float  # best executable plan found (exact when ``exact``)
    upper_bound: float  # no executable plan scores more (== team_return when ``exact``)
    optimum: float  # the unconstrained exact optimum
    exact: bool  # the search finished inside ``max_nodes``
    nodes: int  # joint states expanded
    moves: np.ndarray  # [steps, n] the plan's moves
    guards: np.ndarray  # int32[steps, n] its guards
    rewards: np.ndarray  # float32[steps] its rewards (utility + goal bonus), replayed
    wall_s: float

    @property
    def observation_cost(self) -> float:
        """``optimum - team_return``: return no decentralised team of these inputs recovers
        (at least ``optimum - upper_bound``, at most this when the search did not finish).
        Never negative: a plan level with the optimum can sum its float32 rewards a hair
        above the optimum's."""
        return max(0.0, self.optimum - self.team_return)

    @property
    def steps(self) -> int:
        """Steps of the plan."""
        return int(self.rewards.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k in ("moves", "guards", "rewards"):
            out[k] = np.asarray(out[k]).tolist()
        out["steps"] = self.steps
        out["observation_cost"] = self.observation_cost
        return out


def _children_fn(env: Environment, senv: Environment, space, d: int, k: int):
    """jit: every joint move and every joint guard (by effect) from one state."""
    n = env.n_robots
    move_slots = jnp.asarray(list(itertools.product(range(d), repeat=n)), jnp.int32)  # [M, n]
    guard_slots = jnp.asarray(list(itertools.product(range(k), repeat=n)), jnp.int32)  # [G, n]

    def per_move(state, idx, slots):
        x = jnp.asarray(space.move_cand)[idx, slots]
        ok = jnp.all(jnp.asarray(space.move_ok)[idx, slots])
        relevant = senv.guard_mask(state, x).at[:, 0].set(False)  # [n, Y]: guards with effect
        # per robot, its options by effect: none first, then each relevant guard
        order = jnp.argsort(~relevant, axis=1, stable=True)[:, : k - 1]  # relevant first
        n_rel = jnp.sum(relevant, axis=1)
        options = jnp.concatenate([jnp.zeros((n, 1), jnp.int32), order.astype(jnp.int32)], 1)
        opt_ok = jnp.arange(k)[None, :] <= n_rel[:, None]  # [n, k]

        def per_guard(g):
            y = options[jnp.arange(n), g]
            return env.utility(state, x, y), y, jnp.all(opt_ok[jnp.arange(n), g])

        u, ys, gok = jax.vmap(per_guard)(guard_slots)
        nxt = env.transition(state, x)
        r = u + env.goal_bonus(state, nxt)
        gin = guard_inputs(env, state, x)
        return x, ok, r, ys, gok, relevant, gin, nxt, space.local_index(nxt), env.done(nxt)

    def children(state):
        idx = space.local_index(state)
        moves = jax.vmap(lambda sl: per_move(state, idx, sl))(move_slots)
        return env.observe(state), env.arrived(state), moves

    return jax.jit(children)


def best_executable(
    env: Environment, *, max_nodes: int = MAX_NODES, solved: Any = None, **limits: int
) -> ExecutableResult:
    """Best return a team of memoryless decentralised policies can get (see the module
    docstring): moves chosen from ``env.observe``, guards from ``guard_inputs``.

    Raises ``InvalidParamError`` for a task without an exact space or a random start, and
    ``TooLargeError`` when the unconstrained optimum is beyond ``limits`` (``max_states``,
    ``max_pairs``, ``max_evals`` of :func:`bicl.analysis.optimum.exact_optimum`). ``solved``: the
    ``(OptimumResult, ValueTables)`` of :func:`bicl.analysis.optimum.optimum_with_values` for
    ``env``,
    when the caller has them already.
    """
    if max_nodes < 1:
        raise InvalidParamError(f"max_nodes must be >= 1, got {max_nodes}")
    t0 = time.perf_counter()
    opt, tables = optimum_with_values(env, **limits) if solved is None else solved
    space = exact_space(env)
    senv = exact_guard_env(env)
    n, horizon = env.n_robots, env.max_steps
    d = space.move_cand.shape[1]
    k = min(senv.guard_options_bound, senv.n_guards)
    children = _children_fn(env, senv, space, d, k)
    full = (1 << env.n_guards) - 1
    move_seen: list[dict[bytes, Any]] = [{} for _ in range(n)]
    guard_allowed: list[dict[int, int]] = [{} for _ in range(n)]
    cache: collections.OrderedDict[bytes, Any] = collections.OrderedDict()
    gin_ids: dict[bytes, int] = {}  # guard inputs seen, numbered (tables key on the number)
    best = {"value": -math.inf, "plan": None}
    counter = {"nodes": 0, "open": -math.inf}

    def expand(state):
        """A state's valid joint moves and their children, kept for the latest states."""
        key = np.asarray(space.local_index(state)).tobytes() + np.asarray(state.t).tobytes()
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
        obs, arrived, out = jax.tree.map(np.asarray, children(state))
        valid = np.flatnonzero(out[1])
        x, _, r, ys, gok, rel, gin, nxt, nidx, done = jax.tree.map(lambda a: a[valid], out)
        ids = np.asarray(
            [[gin_ids.setdefault(row.tobytes(), len(gin_ids)) for row in g] for g in gin],
            np.int64,
        ).reshape(len(valid), n)
        r = r.astype(np.float64)
        cache[key] = (obs, arrived, x, r, ys, gok, rel, ids, nxt, nidx, done)
        if len(cache) > _CACHE_STATES:
            cache.popitem(last=False)
        return cache[key]

    def search(state, t, value, plan, done):
        if done or t >= horizon:
            if value > best["value"] + _EPS:
                best["value"], best["plan"] = value, list(plan)
                best["allowed"] = [dict(a) for a in guard_allowed]
            return
        if counter["nodes"] >= max_nodes and best["plan"] is not None:
            here = np.asarray(space.local_index(state))
            counter["open"] = max(counter["open"], value + tables.value(here, horizon - t))
            return
        counter["nodes"] += 1
        obs, arrived, x, r, ys, gok, rel, gin, nxt, nidx, done_next = expand(state)
        h = horizon - t - 1
        obs_keys = [obs[i].tobytes() for i in range(n)]
        fits = np.ones(len(x), bool)  # joint moves that keep every move commitment
        for i in range(n):
            if not arrived[i] and obs_keys[i] in move_seen[i]:
                fits &= x[:, i] == move_seen[i][obs_keys[i]]
        ms = np.flatnonzero(fits)
        bounds = value + r[ms] + tables.values_of(nidx[ms], h)[:, None]  # [m, G]
        bounds = np.where(gok[ms], bounds, -np.inf)
        mi, gi = np.nonzero(bounds > best["value"] + _EPS)
        order = np.argsort(-bounds[mi, gi], kind="stable")
        cands = [(bounds[mi[j], gi[j]], ms[mi[j]], gi[j]) for j in order]
        for bound, m, g in cands:
            if bound <= best["value"] + _EPS:
                break
            if counter["nodes"] >= max_nodes and best["plan"] is not None:
                counter["open"] = max(counter["open"], bound)
                break
            undo = _commit(m, g, arrived, x, ys, rel, gin, obs_keys, move_seen, guard_allowed, full)
            if undo is None:
                continue
            child = jax.tree.map(lambda a, m=m: a[m], nxt)
            plan.append((x[m], gin[m].tolist()))
            search(child, t + 1, value + r[m, g], plan, bool(done_next[m]))
            plan.pop()
            _undo(undo, move_seen, guard_allowed)

    s0 = env.reset(jax.random.PRNGKey(0))
    search(s0, 0, 0.0, [], bool(env.done(s0)))
    exact = counter["nodes"] < max_nodes or counter["open"] <= best["value"] + _EPS
    if best["plan"] is None:
        raise InvalidParamError("no plan keeps the policies' commitments to the horizon")
    # each guard input's policy output: one raw guard with every visit's effect (lowest bit)
    plan, allowed = best["plan"], best["allowed"]
    moves = np.stack([p[0] for p in plan]) if plan else np.zeros((0, n), space.move_cand.dtype)
    guards = np.zeros((len(plan), n), np.int32)
    for t, (_, gkeys) in enumerate(plan):
        for i, gkey in enumerate(gkeys):
            bits = allowed[i][gkey]
            guards[t, i] = (bits & -bits).bit_length() - 1
    rewards = _replay(env, s0, moves, guards)
    team_return = math.fsum(float(v) for v in rewards)
    if abs(team_return - best["value"]) > 1e-4 * max(1.0, abs(team_return)):
        raise AssertionError(f"search value {best['value']} disagrees with replay {team_return}")
    upper = team_return if exact else max(team_return, counter["open"])
    return ExecutableResult(
        team_return=team_return,
        upper_bound=float(upper),
        optimum=opt.team_return,
        exact=bool(exact),
        nodes=counter["nodes"],
        moves=moves,
        guards=guards,
        rewards=rewards,
        wall_s=time.perf_counter() - t0,
    )


def _commit(m, g, arrived, x, ys, rel, gin, obs_keys, move_seen, guard_allowed, full):
    """Record robot by robot what child ``(m, g)`` commits each policy to; None (nothing
    recorded) if a guard clashes with an earlier commitment. Returns what to undo."""
    undo = []
    for i in range(len(obs_keys)):
        gkey = int(gin[m, i])
        before = guard_allowed[i].get(gkey, full)
        y = int(ys[m, g, i])
        # the raw outputs that have this step's effect: the guard itself, or for "none" every
        # output without effect here
        effect = (1 << y) if y else full & ~sum(1 << int(j) for j in np.flatnonzero(rel[m, i]))
        allowed = before & effect
        if not allowed:
            _undo(undo, move_seen, guard_allowed)
            return None
        undo.append(("g", i, gkey, guard_allowed[i].get(gkey)))
        guard_allowed[i][gkey] = allowed
        if not arrived[i]:
            undo.append(("m", i, obs_keys[i], move_seen[i].get(obs_keys[i])))
            move_seen[i][obs_keys[i]] = x[m, i]
    return undo


def _undo(undo, move_seen, guard_allowed) -> None:
    for kind, i, key, old in reversed(undo):
        table = move_seen[i] if kind == "m" else guard_allowed[i]
        if old is None:
            del table[key]
        else:
            table[key] = old


def _replay(env: Environment, s0, moves: np.ndarray, guards: np.ndarray) -> np.ndarray:
    """The plan's rewards as ``bicl.step`` gives them (utility plus goal bonus, unshaped)."""
    stepper = jax.jit(lambda s, x, y: step(env, s, x, y))
    state, out = s0, []
    for x, y in zip(moves, guards, strict=True):
        res = stepper(state, jnp.asarray(x), jnp.asarray(y))
        out.append(np.float32(res.reward))
        state = res.next_state
    return np.asarray(out, np.float32)
