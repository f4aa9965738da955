"""Exact centralised optimum of a task instance (`docs/optimum.md`): the best team return.

``exact_optimum(env)`` runs finite-horizon backward induction over the *joint* state space from
the reset state, with the exact lower level (``solve_guards``, ``c = 0``) inside every step:

    V_h(s) = max_x [ max_y U(s, x, y) + bonus(s, T(s, x)) + V_{h-1}(T(s, x)) ],   V_0 = 0,

with ``h`` the steps left before truncation and ``V_h(s) = 0`` once the whole team has arrived,
so the value is exactly the undiscounted, unshaped return that a rollout of ``bicl.step`` gives
(goal bonus included). The recursion stops early once ``V_h == V_{h-1}`` everywhere: the table
is then the same for every longer horizon.

Action sets:

* **route**: integer velocities ``0..floor(v_max)`` per robot (Δt = 1), so from the all-at-0
  start (``start_spread = 0``) positions stay on the lattice ``{0, 1, .., ceil(L) - 1, L}``.
  This is the optimum over that action set, a lower bound on the task's true optimum:
  continuous velocities could do slightly better (a robot crawling at 0.5 guards more cheaply
  than one at 1 and is still in the zone next step), and so in principle could negative ones
  (a robot stepping back into a zone to guard it).
* **graph**: every move of ``move_mask`` (the task's whole action set): the true optimum.

Symmetry: robots are interchangeable in both tasks (utility, dynamics, guard feasibility and the
goal bonus are invariant under permuting robots, which :func:`is_symmetric` checks numerically
before we rely on it), so a joint state is a multiset of per-robot local states, stored sorted:
``C(P + n - 1, n)`` states instead of ``P^n``. Robots that share a local state have the same
moves and permuting their moves permutes nothing else, so only sorted move-slot tuples are kept
for them. An arrived route robot keeps one move (its move changes nothing).

Layout: per state, its valid joint moves in lexicographic slot order (CSR: ``offsets``), with
the reward and successor of every (state, move) pair batch-evaluated once by ``jit(vmap(...))``
(rewards do not depend on ``t``); each backup is then a gather, a segment max and a segment
argmax in NumPy. A done state has one zero-reward self-loop, so its value stays 0.

Sizes are counted in closed form before any work: beyond ``max_states`` joint states,
``max_pairs`` state-move pairs or ``max_evals`` utility evaluations (pairs x the guard
enumeration's combinations) :class:`~bicl.errors.TooLargeError` says which limit and by how much.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import resource
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from bicl.analysis.optimum_space import (
    ValueTables,
    count_states,
    enumerate_states,
    is_symmetric,
    padded,
    pair_counts,
    play,
    replay,
    space_for,
    valid_moves,
)
from bicl.errors import InvalidParamError, TooLargeError
from bicl.rl.evaluation import Rollout
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import Environment, dynamics_only, exact_guard_env, guard_value_bound

#: default limits, sized so the largest instance allowed runs in a few minutes on two CPU cores
MAX_STATES = 2_000_000
MAX_PAIRS = 30_000_000
MAX_EVALS = 3_000_000_000
_EVAL_BATCH = 8192  # pairs per jitted evaluation call (fixed shape: one compilation)
_EVAL_ELEMS = 1 << 21  # pairs x guard combinations per call (bounds the solver's temporaries)
_BUCKET_FROM = 50_000_000  # utility evaluations above which pairs are bucketed by option count
_MASK_CHUNK = 1 << 19  # dense state x joint-move mask entries built at a time
_BACKUP_CHUNK = 1 << 22  # pairs per backup chunk (bounds temporary memory)
_RESOLVE_CHUNK = 1 << 22  # pairs gathered at a time when a backup makes bounds exact


@dataclasses.dataclass(frozen=True)
class OptimumResult:
    """Exact optimum of one instance and one optimal joint trajectory (robot identities kept).

    ``positions[t]`` holds each robot's local state before step ``t`` (route: position; graph:
    node id) and ``positions[-1]`` the final one; ``moves[t]``, ``guards[t]`` and ``rewards[t]``
    are step ``t``'s joint move, exact guards and unshaped reward (utility + goal bonus).
    ``team_return`` is the (exactly rounded) sum of ``rewards``.
    """

    team_return: float
    dp_value: float  # V_T(s_0) of the table (float32 rewards summed in float64)
    positions: np.ndarray  # [steps + 1, n]
    moves: np.ndarray  # [steps, n]
    guards: np.ndarray  # int32[steps, n]
    rewards: np.ndarray  # float32[steps]
    terminated: bool  # the whole team arrived within the horizon
    n_states: int  # joint states in the table (after symmetry reduction)
    n_pairs: int  # (state, joint move) pairs evaluated
    n_evals: int  # utility evaluations inside the exact guard enumeration
    n_local: int  # per-robot local states
    n_moves: int  # per-robot move candidates
    symmetric: bool  # states were reduced by robot symmetry
    backups: int  # backward-induction steps run before the table was stationary
    table_bytes: int  # memory of the DP arrays (rewards, successors, option counts, policy, ...)
    peak_rss_bytes: int  # peak resident memory of this process when done
    wall_s: float
    action_set: str

    @property
    def steps(self) -> int:
        """Number of steps of the optimal trajectory."""
        return int(self.rewards.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (trajectory arrays as nested lists)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for k in ("positions", "moves", "guards", "rewards"):
            out[k] = np.asarray(out[k]).tolist()
        out["steps"] = self.steps
        return out


def exact_optimum(
    env: Environment,
    *,
    symmetric: bool | None = None,
    max_states: int = MAX_STATES,
    max_pairs: int = MAX_PAIRS,
    max_evals: int = MAX_EVALS,
) -> OptimumResult:
    """Exact best team return of ``env`` from its (deterministic) reset state, and a trajectory.

    Args:
        env: a route or graph environment (route needs ``start_spread = 0``).
        symmetric: reduce joint states by robot symmetry; ``None`` does so when
            :func:`is_symmetric` confirms it, ``True`` insists (``InvalidParamError`` if not),
            ``False`` searches all ordered joint states.
        max_states, max_pairs, max_evals: size limits on joint states, (state, joint move)
            pairs and utility evaluations of the guard enumeration; beyond any of them
            ``TooLargeError`` is raised before any work.

    Returns:
        :class:`OptimumResult`: ``team_return`` is the undiscounted, unshaped return (goal bonus
        included) of the optimal trajectory, which replaying its moves and guards through
        ``bicl.step`` reproduces.
    """
    limits = {"max_states": max_states, "max_pairs": max_pairs, "max_evals": max_evals}
    return _solve(env, symmetric, keep_values=False, **limits)[0]


def optimum_with_values(
    env: Environment, *, symmetric: bool | None = None, **limits: int
) -> tuple[OptimumResult, ValueTables]:
    """:func:`exact_optimum` and its :class:`ValueTables` (``V_h`` of every joint state for
    every horizon ``h``; memory ``joint states x backups x 8`` bytes)."""
    return _solve(env, symmetric, keep_values=True, **limits)


def _solve(
    env: Environment,
    symmetric: bool | None,
    keep_values: bool,
    max_states: int = MAX_STATES,
    max_pairs: int = MAX_PAIRS,
    max_evals: int = MAX_EVALS,
) -> tuple[OptimumResult, ValueTables | None]:
    t0 = time.perf_counter()
    space = space_for(env)
    n, p_local, d = env.n_robots, len(space.values), space.move_cand.shape[1]
    s0 = env.reset(jax.random.PRNGKey(0))
    idx0 = np.asarray(space.local_index(s0))
    if not np.array_equal(idx0, np.asarray(space.local_index(env.reset(jax.random.PRNGKey(1))))):
        raise InvalidParamError("the exact optimum needs a deterministic reset state")

    n_states = count_states(p_local, n, symmetric is not False)
    if n_states > max_states:  # before enumerating anything
        raise TooLargeError(
            f"exact optimum of {n} robots over {p_local} local states is too large: "
            f"{n_states:,} joint states (limit max_states={max_states:,})"
        )
    if symmetric is None:
        symmetric = is_symmetric(env, space)
    elif symmetric and not is_symmetric(env, space):
        raise InvalidParamError(f"{type(env).__name__} is not symmetric in its robots")
    n_states = count_states(p_local, n, symmetric)
    if n_states > max_states:
        raise TooLargeError(
            f"exact optimum of {n} robots over {p_local} local states is too large: "
            f"{n_states:,} joint states (limit max_states={max_states:,})"
        )

    states = enumerate_states(p_local, n, symmetric)
    radix = p_local ** np.arange(n - 1, -1, -1, dtype=np.int64)
    keys = states.astype(np.int64) @ radix  # increasing: the enumeration is lexicographic
    done = np.asarray(jax.jit(jax.vmap(lambda i: env.done(space.make_state(i))))(states))
    counts = np.where(done, 1, pair_counts(states, space.move_ok.sum(axis=1), symmetric))
    n_pairs = int(counts[~done].sum())
    if n_pairs > max_pairs:  # before evaluating anything
        raise TooLargeError(
            f"exact optimum of {n} robots over {p_local} local states ({n_states:,} joint "
            f"states) is too large: {n_pairs:,} state-move pairs (limit max_pairs={max_pairs:,})"
        )

    offsets = np.zeros(n_states + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    slots = np.asarray(list(itertools.product(range(d), repeat=n)), np.int32).reshape(-1, n)
    cols = np.arange(n)
    rows_per_chunk = max(1, _MASK_CHUNK // len(slots))

    def chunks():
        """Per chunk of states: its valid pairs (state row, joint moves) and their places."""
        for lo in range(0, n_states, rows_per_chunk):
            st = states[lo : lo + rows_per_chunk].astype(np.int32)
            dn = done[lo : lo + len(st)]
            ok = valid_moves(space, st, slots, symmetric) & ~dn[:, None]
            if not np.array_equal(ok.sum(axis=1), np.where(dn, 0, counts[lo : lo + len(st)])):
                raise AssertionError("closed-form pair counts disagree with the enumeration")
            b, a = np.nonzero(ok)  # row-major: by state, then slot order, as offsets expect
            where = offsets[lo + b] + (np.arange(len(b)) - np.searchsorted(b, b))
            yield lo, dn, where, st[b], space.move_cand[st[b[:, None], cols], slots[a]], a

    # pass 1: each pair's largest per-robot count of (relevant) feasible guards, so the exact
    # enumeration runs at k^n for the pair's own k instead of the task-wide bound K^n
    senv = exact_guard_env(env)
    k_bound = min(senv.guard_options_bound, senv.n_guards)
    # (small instances skip it: one compilation is cheaper than the pass)
    per_k = hasattr(getattr(senv, "params", None), "guard_bound")
    per_k = per_k and n_pairs * k_bound**n > _BUCKET_FROM
    # a task's cheap bound on the guards' value (graph): pass 1 then also gives every pair its
    # successor and bounded reward, and the enumeration runs only where a backup needs it
    x0 = jnp.asarray(space.move_cand[idx0, 0])
    lazy = per_k and guard_value_bound(senv, space.make_state(jnp.asarray(idx0)), x0) is not None

    def successor(s, x):
        s_next = env.transition(s, x)
        nidx = space.local_index(s_next)
        return s_next, jnp.sort(nidx) if symmetric else nidx

    def k_of(idx, x):
        s = space.make_state(idx)
        k = jnp.max(jnp.sum(senv.guard_mask(s, x), axis=1))
        if not lazy:
            return k
        bound, exact = guard_value_bound(senv, s, x)
        s_next, nidx = successor(s, x)
        return k, bound + env.goal_bonus(s, s_next), exact, nidx

    k_batch = jax.jit(jax.vmap(k_of))
    kpair = np.full(offsets[-1], k_bound, np.int8)
    reward = np.zeros(offsets[-1], np.float32)
    nxt = np.zeros(offsets[-1], np.int32)
    exact = np.zeros(offsets[-1] if lazy else 0, bool)  # lazy: the pair's reward is exact
    slot_of = np.zeros(offsets[-1] if lazy else 0, np.int32)  # lazy: its joint move's slots
    if per_k:
        for _, _, where, pidx, xs, a in chunks():
            for blo in range(0, len(where), _EVAL_BATCH):
                sl = slice(blo, blo + _EVAL_BATCH)
                out = padded(k_batch, _EVAL_BATCH, pidx[sl], xs[sl])
                if not lazy:
                    kpair[where[sl]] = out
                    continue
                kpair[where[sl]], reward[where[sl]], exact[where[sl]] = out[:3]
                nxt[where[sl]] = np.searchsorted(keys, out[3].astype(np.int64) @ radix)
                slot_of[where[sl]] = a[sl]
    kpair[offsets[np.flatnonzero(done)]] = 0  # self-loops of done states: not evaluated
    if lazy:  # already exact where the bound is (and at done states' self-loops)
        exact[offsets[np.flatnonzero(done)]] = True
    # the enumeration's evaluations at most (lazy: only the pairs whose bound is not exact)
    todo = kpair[~exact] if lazy else kpair
    n_evals = int(sum(int(np.sum(todo == k)) * k**n for k in range(1, k_bound + 1)))
    if n_evals > max_evals:
        raise TooLargeError(
            f"exact optimum of {n} robots over {p_local} local states ({n_states:,} joint "
            f"states, {n_pairs:,} state-move pairs) is too large: {n_evals:,} utility "
            f"evaluations in the guard enumeration (limit max_evals={max_evals:,})"
        )

    # pass 2: rewards and successors, one jitted solver per option count k
    def pair_fn(solver_env):
        def pair(idx, x):
            s = space.make_state(idx)
            _, u = solve_guards(solver_env, s, x, return_value=True)
            s_next, nidx = successor(s, x)
            return u + env.goal_bonus(s, s_next), nidx

        return jax.jit(jax.vmap(pair))

    solvers = {
        k: pair_fn(senv.replace(params=senv.params.replace(guard_bound=k)) if per_k else senv)
        for k in (range(1, k_bound + 1) if per_k else [k_bound])
    }

    def evaluate(where, pidx, xs):
        """Exact rewards and successors of the pairs at ``where`` (states ``pidx``, moves
        ``xs``), each at its own option count; returns the utility evaluations spent."""
        kp, spent = kpair[where], 0
        for k in np.unique(kp):
            sel = np.flatnonzero(kp == k)
            batch = int(min(_EVAL_BATCH, max(64, _EVAL_ELEMS // int(k) ** n)))
            batch = 64 if len(sel) <= 64 else batch  # a few pairs (lazy): two shapes only
            for blo in range(0, len(sel), batch):
                bs = sel[blo : blo + batch]
                r, nidx = padded(solvers[int(k)], batch, pidx[bs], xs[bs])
                reward[where[bs]] = r
                nxt[where[bs]] = np.searchsorted(keys, nidx.astype(np.int64) @ radix)
            spent += len(sel) * int(k) ** n
        return spent

    def resolve(where):
        """Lazy: make the rewards at pair indices ``where`` exact, counting the evaluations."""
        nonlocal n_evals
        # in blocks: a backup can open 1e7+ pairs, whose states and moves would otherwise be
        # gathered at once (gigabytes on route/N5_M4)
        for lo in range(0, len(where), _RESOLVE_CHUNK):
            w = where[lo : lo + _RESOLVE_CHUNK]
            sid = np.searchsorted(offsets, w, side="right") - 1
            st = states[sid].astype(np.int32)
            xs = space.move_cand[st, slots[slot_of[w]]]
            n_evals += evaluate(w, st, xs)
            exact[w] = True

    if lazy:
        n_evals = 0  # counted as the backups resolve pairs
    else:
        for _, _, where, pidx, xs, _ in chunks():
            evaluate(where, pidx, xs)
    # a done state: one zero-reward self-loop, so V stays 0 without special cases
    ds = np.flatnonzero(done)
    nxt[offsets[ds]] = ds
    reward[offsets[ds]] = 0.0

    policy, v, values = _backward_induction(
        reward, nxt, offsets, counts, env.max_steps, keep_values,
        exact=exact if lazy else None, resolve=resolve,
    )  # fmt: skip
    traj = replay(env, space, s0, policy, slots, symmetric, keys, radix, offsets, nxt)
    positions, moves, guards, rewards, terminated = traj
    team_return = math.fsum(float(r) for r in rewards)
    dp_value = float(v[int(np.searchsorted(keys, np.sort(idx0).astype(np.int64) @ radix))])
    if abs(dp_value - team_return) > 1e-4 * max(1.0, abs(dp_value)):  # float32 rounding only
        raise AssertionError(f"DP value {dp_value} disagrees with its replay {team_return}")
    arrays = (reward, nxt, kpair, offsets, counts, states, keys, *policy)
    table_bytes = sum(a.nbytes for a in arrays)
    tables = None
    if keep_values:
        tables = ValueTables(keys=keys, radix=radix, symmetric=bool(symmetric), values=values)
    return OptimumResult(
        team_return=team_return,
        dp_value=dp_value,
        positions=positions,
        moves=moves,
        guards=guards,
        rewards=rewards,
        terminated=terminated,
        n_states=n_states,
        n_pairs=n_pairs,
        n_evals=n_evals,
        n_local=p_local,
        n_moves=d,
        symmetric=bool(symmetric),
        backups=len(policy),
        table_bytes=int(table_bytes),
        peak_rss_bytes=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        wall_s=time.perf_counter() - t0,
        action_set=space.action_set,
    ), tables


def _backward_induction(
    reward, nxt, offsets, counts, horizon, keep_values=False, exact=None, resolve=None
):
    """``(policy, V, values)``: ``policy[h - 1][s]`` is the offset (within ``s``'s pairs) of the
    first best move with ``h`` steps left, ``V`` the value table with ``horizon`` steps left and
    ``values`` every ``V_h`` from ``h = 0`` (only with ``keep_values``; else empty). Stops once
    the table is stationary (the last policy then holds for every longer horizon).

    With ``exact`` (bool per pair), a pair's ``reward`` is an upper bound where ``exact`` is
    false, and ``resolve(pairs)`` makes it exact (setting ``reward`` and ``exact``). Before each
    backup, every bounded pair whose bound reaches its state's best exact value is resolved
    (in a state with no exact pair yet, first its best bounded one), so the maximum and the
    first best move are those of the fully evaluated table."""
    n_states = len(counts)
    dtype = np.int16 if counts.max() < 2**15 else np.int32
    # state chunks of about _BACKUP_CHUNK pairs each, aligned to state boundaries
    cuts = np.searchsorted(offsets, np.arange(0, offsets[-1], _BACKUP_CHUNK), side="right") - 1
    bounds = np.unique(np.concatenate([cuts, [n_states]]))
    chunks = [
        (offsets[slo], offsets[shi], offsets[slo:shi] - offsets[slo], counts[slo:shi])
        for slo, shi in zip(bounds[:-1], bounds[1:], strict=True)
    ]
    v_prev = np.zeros(n_states, np.float64)
    policy: list[np.ndarray] = []
    values: list[np.ndarray] = [v_prev] if keep_values else []
    for _ in range(horizon):
        while exact is not None:  # resolve until every possible maximum is exact
            need = []
            for plo, phi, starts, cnt in chunks:
                q = reward[plo:phi] + v_prev[nxt[plo:phi]]
                ex = exact[plo:phi]
                best_exact = np.repeat(np.maximum.reduceat(np.where(ex, q, -np.inf), starts), cnt)
                open_ = ~ex & (q >= best_exact)
                none = np.repeat(np.logical_or.reduceat(ex, starts), cnt) == 0
                if np.any(open_ & none):  # states without an exact pair: their best bound
                    qb = np.where(open_ & none, q, -np.inf)
                    top = np.repeat(np.maximum.reduceat(qb, starts), cnt)
                    hit = np.flatnonzero(open_ & none & (qb == top))
                    seg = np.searchsorted(starts, hit, side="right") - 1
                    first = np.unique(seg, return_index=True)[1]
                    open_ &= ~none
                    open_[hit[first]] = True
                need.append(plo + np.flatnonzero(open_))
            need = np.concatenate(need)
            if not len(need):
                break
            resolve(need)
        v = np.empty(n_states, np.float64)
        best = np.empty(n_states, dtype)
        for (plo, phi, starts, cnt), slo, shi in zip(chunks, bounds[:-1], bounds[1:], strict=True):
            q = reward[plo:phi] + v_prev[nxt[plo:phi]]
            m = np.maximum.reduceat(q, starts)
            hit = q == np.repeat(m, cnt)
            first = np.minimum.reduceat(np.where(hit, np.arange(len(q)), len(q)), starts)
            v[slo:shi] = m
            best[slo:shi] = first - starts
        policy.append(best)
        if np.array_equal(v, v_prev):
            break
        if keep_values:
            values.append(v)
        v_prev = v
    return policy, v, tuple(values)


# --------------------------------------------------------------------------------------------
# the value alone, for reference tables and optimality gaps

_VALUE_CACHE: dict[tuple, float | None] = {}
#: shipped optima of the presets and frozen graphs (``scripts/build_optima.py`` writes it)
OPTIMA_TABLE = "data/optima.json"
#: limits for computing an optimum the table lacks at the end of a training (seconds, not hours)
QUICK_LIMITS: dict[str, int] = {"max_pairs": 2_000_000, "max_evals": 300_000_000}


def _env_key(env: Environment) -> tuple:
    leaves, tree = jax.tree.flatten(env)
    return (type(env), str(tree), *(np.asarray(v).tobytes() for v in leaves))


# The shipped table's keys were computed when the built-in tasks lived in ``bicl.envs``; a digest
# names a task class by that module still, so every key (and the optimum it finds) stays valid.
_DIGEST_MODULES = {
    "bicl.tasks.route.env": "bicl.envs.route",
    "bicl.tasks.graph.env": "bicl.envs.graph",
}


def params_digest(env: Environment) -> str:
    """SHA-256 of the environment's type, structure and parameter bytes: the table's key, so an
    instance changed by any override never picks up another instance's optimum. Parameters that
    only change what robots observe are left out (``dynamics_only``): the
    centralised optimum does not depend on them."""
    import hashlib

    kind, tree, *leaves = _env_key(dynamics_only(env))
    module = _DIGEST_MODULES.get(kind.__module__, kind.__module__)
    h = hashlib.sha256(f"{module}.{kind.__qualname__}|{tree}".encode())
    for leaf in leaves:
        h.update(len(leaf).to_bytes(8, "little"))
        h.update(leaf)
    return h.hexdigest()


_TABLE: dict[str, dict] | None = None


def optima_table() -> dict[str, dict]:
    """The shipped table ``{params_digest: {"name", "team_return", ...}}`` (read once)."""
    global _TABLE
    if _TABLE is None:
        import json
        from importlib import resources

        path = resources.files("bicl").joinpath(OPTIMA_TABLE)
        _TABLE = json.loads(path.read_text()) if path.is_file() else {}
    return _TABLE


def known_optimum(env: Environment) -> float | None:
    """The optimum of ``env`` from the shipped table, or ``None`` if it is not in it."""
    entry = optima_table().get(params_digest(env))
    return None if entry is None else float(entry["team_return"])


#: OptimumResult fields a shipped plan keeps from its solve (the rest is rebuilt by replaying it)
PLAN_STATS = (
    "n_states", "n_pairs", "n_evals", "symmetric", "backups", "table_bytes", "peak_rss_bytes",
    "wall_s",
)  # fmt: skip


def plan_entry(result: OptimumResult) -> dict[str, Any]:
    """The table entry's ``plan`` of a solved instance: its moves and its solve's sizes."""
    return {
        "moves": np.asarray(result.moves).tolist(),
        **{k: getattr(result, k) for k in PLAN_STATS},
    }


def shipped_optimum(env: Environment) -> OptimumResult | None:
    """The optimum of ``env`` from the plan in the shipped table, for instances solved there
    beyond the default limits (``None`` when the table holds no plan for ``env``).

    The plan's moves are played from reset with the guards solved exactly at every step, as
    :func:`exact_optimum`'s own replay does; its sizes and ``wall_s`` are those of the solve
    that found it. Raises ``InvalidParamError`` when the replay no longer gives the table's
    value (the task's code changed since; rebuild the entry with ``scripts/build_optima.py``).
    """
    entry = optima_table().get(params_digest(env))
    if entry is None or "plan" not in entry:
        return None
    plan, space = entry["plan"], space_for(env)
    moves = np.asarray(plan["moves"], space.move_cand.dtype).reshape(-1, env.n_robots)
    s0 = env.reset(jax.random.PRNGKey(0))
    traj = play(env, space, s0, lambda t, _: (moves[t], None), len(moves))
    positions, moves, guards, rewards, terminated = traj
    team_return = math.fsum(float(r) for r in rewards)
    if abs(team_return - float(entry["team_return"])) > 1e-4 * max(1.0, abs(team_return)):
        raise InvalidParamError(
            f"the shipped plan of {entry['name']} replays to {team_return:.4f}, not the table's "
            f"{entry['team_return']:.4f}: the task changed since it was solved"
        )
    return OptimumResult(
        team_return=team_return,
        dp_value=float(entry["team_return"]),
        positions=positions,
        moves=moves,
        guards=guards,
        rewards=rewards,
        terminated=terminated,
        n_local=len(space.values),
        n_moves=int(space.move_cand.shape[1]),
        action_set=space.action_set,
        **{k: plan[k] for k in PLAN_STATS},
    )


def optimum_return(env: Environment, **limits: int) -> float | None:
    """``exact_optimum(env).team_return``, or ``None`` when the instance is too large
    (``TooLargeError``) or has no exact optimum here (a random start, another task).

    The shipped table (:func:`known_optimum`) answers first; otherwise the value is computed
    and cached per process on the environment's parameters.
    ``limits`` are passed on (``max_states``, ``max_pairs``, ``max_evals``).
    """
    known = known_optimum(env)
    if known is not None:
        return known
    key = (_env_key(dynamics_only(env)), tuple(sorted(limits.items())))
    if key not in _VALUE_CACHE:
        try:
            _VALUE_CACHE[key] = exact_optimum(env, **limits).team_return
        except (TooLargeError, InvalidParamError):
            _VALUE_CACHE[key] = None
    return _VALUE_CACHE[key]


def optimality_gap(optimum: float | None, achieved: float) -> float | None:
    """``(optimum - achieved) / |optimum|`` (``None`` without an optimum; ``0`` if both are 0)."""
    if optimum is None:
        return None
    if optimum == 0:
        return 0.0 if achieved == 0 else math.inf
    return (optimum - achieved) / abs(optimum)


def as_rollout(env: Environment, result: OptimumResult) -> Rollout:
    """The optimal trajectory as a ``Rollout`` (states rebuilt by replaying the moves)."""
    s = env.reset(jax.random.PRNGKey(0))
    states = []
    for x in result.moves:
        states.append(s)
        s = env.transition(s, jnp.asarray(x))
    steps = result.steps
    if steps == 0:  # an episode over at reset: one state, nothing played
        states = [s]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *states)
    n = env.n_robots
    return Rollout(
        ret=jnp.asarray(result.team_return, jnp.float32),
        length=jnp.asarray(steps, jnp.int32),
        states=stacked,
        x=jnp.asarray(result.moves if steps else np.zeros((1, n), result.moves.dtype)),
        y=jnp.asarray(result.guards if steps else np.zeros((1, n), np.int32)),
        reward=jnp.asarray(result.rewards if steps else np.zeros(1, np.float32)),
        active=jnp.ones((max(steps, 1),), bool).at[0].set(steps > 0),
        arrived=jnp.asarray(result.terminated),
    )
