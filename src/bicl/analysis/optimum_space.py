"""The exact solver's state space (:mod:`bicl.analysis.optimum`): the task's
:class:`~bicl.tasks.protocol.ExactSpace`, team symmetry, the enumeration of joint states and
their (state, joint move) pairs, the value tables, and playing a plan back through the task."""

from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np

from bicl.errors import InvalidParamError
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import Environment, ExactSpace, exact_space, step

# --------------------------------------------------------------------------------------------
# per-task discretisation (the task's own ``exact_space``)


def space_for(env: Environment) -> ExactSpace:
    space = exact_space(env)
    if space is None:
        raise InvalidParamError(
            f"no exact optimum for {type(env).__name__}: the task defines no exact_space()"
        )
    return space


# --------------------------------------------------------------------------------------------
# symmetry


def is_symmetric(env: Environment, space: ExactSpace | None = None, n_samples: int = 16) -> bool:
    """Whether permuting robots (with their moves and guards) leaves the utility, the goal bonus,
    the successor, the guard mask and arrival permuted alike, on random valid samples.

    A numerical check (seeded, ``n_samples`` draws), not a proof; it catches tasks with
    robot-specific parameters, which is what the DP's state reduction must not meet.
    """
    space = space or space_for(env)
    n = env.n_robots
    if n == 1:
        return True
    rng = np.random.default_rng(0)

    def outcome(idx, x, y):
        s = space.make_state(idx)
        nxt = env.transition(s, x)
        scal = jnp.stack([env.utility(s, x, y), env.goal_bonus(s, nxt)])
        return scal, space.local_index(nxt), env.guard_mask(s, x), env.arrived(s)

    outcome = jax.jit(outcome)
    for _ in range(n_samples):
        idx = rng.integers(0, len(space.values), n)
        slot = [rng.choice(np.flatnonzero(space.move_ok[v])) for v in idx]
        x = jnp.asarray(space.move_cand[idx, slot])
        idx = jnp.asarray(idx, jnp.int32)
        mask = np.asarray(env.guard_mask(space.make_state(idx), x))
        y = jnp.asarray([rng.choice(np.flatnonzero(m)) for m in mask], jnp.int32)
        perm = rng.permutation(n)
        a = [np.asarray(v) for v in outcome(idx, x, y)]
        b = [np.asarray(v) for v in outcome(idx[perm], x[perm], y[perm])]
        if not np.allclose(a[0], b[0], rtol=1e-5, atol=1e-5):
            return False
        if not all(np.array_equal(u[perm], w) for u, w in zip(a[1:], b[1:], strict=True)):
            return False
    return True


# --------------------------------------------------------------------------------------------
# the DP


def padded(fn, batch: int, idx: np.ndarray, xs: np.ndarray):
    """``fn(idx, xs)`` on exactly ``batch`` rows (padded by repeating row 0), cut back."""
    take = len(idx)
    pad = batch - take
    out = fn(
        jnp.asarray(np.concatenate([idx, np.repeat(idx[:1], pad, 0)])),
        jnp.asarray(np.concatenate([xs, np.repeat(xs[:1], pad, 0)])),
    )
    return jax.tree.map(lambda a: np.asarray(a)[:take], out)


def count_states(p_local: int, n: int, symmetric: bool = True) -> int:
    """Joint states over ``p_local`` per-robot states: multisets when symmetric, else tuples."""
    return math.comb(p_local + n - 1, n) if symmetric else p_local**n


def enumerate_states(p_local: int, n: int, symmetric: bool) -> np.ndarray:
    """int[S, n] joint local-state tuples, lexicographic (so their keys increase)."""
    dtype = np.int16 if p_local < 2**15 else np.int32
    if symmetric:
        gen = itertools.combinations_with_replacement(range(p_local), n)
    else:
        gen = itertools.product(range(p_local), repeat=n)
    return np.fromiter(itertools.chain.from_iterable(gen), dtype=dtype).reshape(-1, n)


def pair_counts(states: np.ndarray, n_ok: np.ndarray, symmetric: bool) -> np.ndarray:
    """int64[S]: valid joint moves per state. A group of ``k`` robots sharing a local state with
    ``c`` moves has ``C(c + k - 1, k)`` sorted slot tuples (``c^k`` unreduced)."""
    c = n_ok[states].astype(np.int64)  # [S, n]
    num = np.ones(len(states), np.int64)
    den = np.ones(len(states), np.int64)
    run = np.zeros(len(states), np.int64)
    for i in range(states.shape[1]):
        if symmetric and i > 0:
            run = np.where(states[:, i] == states[:, i - 1], run + 1, 1)
        else:
            run = np.ones(len(states), np.int64)
        num *= c[:, i] + run - 1
        den *= run
    return num // den


def valid_moves(space: ExactSpace, states: np.ndarray, slots: np.ndarray, symmetric: bool):
    """bool[B, A]: which joint slot tuples are kept for each state (same order as counted)."""
    ok = np.ones((len(states), len(slots)), bool)
    for i in range(states.shape[1]):
        ok &= space.move_ok[states[:, i][:, None], slots[None, :, i]]
    if symmetric:
        for i in range(states.shape[1] - 1):
            same = states[:, i] == states[:, i + 1]
            ok &= ~same[:, None] | (slots[None, :, i] <= slots[None, :, i + 1])
    return ok


@dataclasses.dataclass(frozen=True)
class ValueTables:
    """The optimum's value of every joint state at every horizon, for searches that need an
    upper bound on what is left (``bicl.analysis.executable``). ``value(idx, h)`` is ``V_h`` of the
    joint
    state with per-robot local indices ``idx`` (robot order free when ``symmetric``)."""

    keys: np.ndarray  # int64[S]: sorted joint-state keys
    radix: np.ndarray  # int64[n]
    symmetric: bool
    values: tuple[np.ndarray, ...]  # values[h] = V_h, h = 0 .. stationary; V_h = values[-1] after

    def value(self, idx: np.ndarray, h: int) -> float:
        """``V_h`` of the joint state ``idx`` (int[n] local indices)."""
        return float(self.values_of(np.asarray(idx)[None], h)[0])

    def values_of(self, idx: np.ndarray, h: int) -> np.ndarray:
        """float64[B]: ``V_h`` of a batch of joint states ``idx`` (int[B, n])."""
        idx = np.sort(idx, axis=1) if self.symmetric else np.asarray(idx)
        sid = np.searchsorted(self.keys, idx.astype(np.int64) @ self.radix)
        return self.values[min(h, len(self.values) - 1)][sid]


def play(env, space, state, choose, n_steps):
    """Play ``n_steps`` joint moves from ``state`` through ``bicl.step``, the guards solved
    exactly at every step, until the team has arrived. ``choose(t, state)`` gives step ``t``'s
    joint move and a check of its successor (or ``None``). Returns positions, moves, guards,
    rewards (each step's own, as any rollout would get them) and whether the team arrived."""
    n = env.n_robots
    guard_fn = jax.jit(lambda s, x: solve_guards(env, s, x))
    positions, moves, guards, rewards = [], [], [], []
    terminated = bool(env.done(state))
    for t in range(n_steps):
        if terminated:
            break
        x, check = choose(t, state)
        x = jnp.asarray(x)
        y = guard_fn(state, x)
        out = step(env, state, x, y)
        if check is not None:
            check(out.next_state)
        positions.append(space.values[np.asarray(space.local_index(state))])
        moves.append(np.asarray(x))
        guards.append(np.asarray(y))
        rewards.append(np.float32(out.reward))
        state = out.next_state
        terminated = bool(env.done(state))
    positions.append(space.values[np.asarray(space.local_index(state))])
    return (
        np.stack(positions),
        np.stack(moves) if moves else np.zeros((0, n), space.move_cand.dtype),
        np.stack(guards).astype(np.int32) if guards else np.zeros((0, n), np.int32),
        np.asarray(rewards, np.float32),
        terminated,
    )


def replay(env, space, s0, policy, slots, symmetric, keys, radix, offsets, nxt):
    """Follow the optimal policy from ``s0`` (robot identities kept: the sorted state's move
    ``k`` goes to the robot sorted ``k``-th), checking each successor against the DP table."""
    n, horizon = env.n_robots, env.max_steps

    def choose(t, state):
        idx = np.asarray(space.local_index(state))
        order = np.argsort(idx, kind="stable") if symmetric else np.arange(n)
        sidx = idx[order]
        sid = int(np.searchsorted(keys, sidx.astype(np.int64) @ radix))
        k = int(policy[min(horizon - t, len(policy)) - 1][sid])
        a = np.flatnonzero(valid_moves(space, sidx[None], slots, symmetric)[0])[k]
        x = np.empty(n, space.move_cand.dtype)
        x[order] = space.move_cand[sidx, slots[a]]

        def check(s_next):
            nidx = np.asarray(space.local_index(s_next))
            nkey = (np.sort(nidx) if symmetric else nidx).astype(np.int64) @ radix
            if int(np.searchsorted(keys, nkey)) != int(nxt[offsets[sid] + k]):
                raise AssertionError("DP successor disagrees with the environment")

        return x, check

    return play(env, space, s0, choose, horizon)
