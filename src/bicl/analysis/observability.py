"""How much of the optimiser's guard choice a robot's local information carries, before any RL.

The imitation policy ``eta^i`` chooses robot ``i``'s guard from its observation and the moves of
itself and the robots it observes (``Imitation.inputs``). Its target is the lower level's guard
``y*_i(s, x)``, which depends on the whole team. What ``eta^i`` cannot see, it cannot match.

The measurement works on the task's exact lattice (``ExactSolvable``: per-robot local
states and moves, the same ones the exact optimum uses), so every quantity is a finite count:

1. **anchors**: the joint states and moves along the exact optimum's plan and along episodes of a
   *lattice random team* (each robot draws a lattice move uniformly at every step);
2. for every anchor and robot ``i``, ``draws`` **completions**: every teammate that ``i`` does not
   observe at the anchor gets a uniformly drawn local state and move; a completion counts only if
   ``eta^i``'s input is exactly the anchor's (under a sensing range, a redrawn teammate that lands
   in range is seen, so that completion is dropped). The anchor itself is always one completion;
3. the **best local guard** at the anchor is the most frequent ``y*_i`` over its completions, and
   ``accuracy`` the mean frequency of that guard: no rule of ``eta^i``'s input does better on this
   distribution. ``regret`` is the utility lost per step when robot ``i`` alone plays it instead
   of ``y*_i``, summed over robots (the R-Gap a best imitation would show per step).

Where each robot observes every teammate, nothing is redrawn: accuracy 1, regret 0.
`docs/observability.md` has the measurements.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bicl.analysis.optimum import as_rollout
from bicl.learners.imitation import Imitation, ImitationConfig
from bicl.rl.evaluation import rollout
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import Environment, ExactSpace, exact_space

__all__ = ["ImitationBound", "imitation_bound", "observed_teammates"]


def observed_teammates(env: Environment) -> float | None:
    """Teammates each robot observes under a fixed network (mean over robots), else None."""
    graph = getattr(getattr(env, "params", None), "comm_graph", None)
    return None if graph is None else float(np.asarray(graph).sum(axis=1).mean())


@dataclasses.dataclass(frozen=True)
class ImitationBound:
    """What local information allows (see the module docstring)."""

    anchors: int  # joint steps measured
    draws: int  # completions drawn per anchor and robot
    accuracy: float  # best local rule, mean over anchors and robots
    per_robot: tuple[float, ...]
    ambiguous: float  # fraction of (anchor, robot) pairs whose completions disagree on y*_i
    regret: float  # utility lost per step by the best local guards (sum over robots, mean)
    trained_accuracy: float | None  # eta's networks fitted to the completions

    def to_dict(self) -> dict:
        """JSON-ready."""
        return dataclasses.asdict(self)


def _slots(space: ExactSpace, idx: jax.Array, x: jax.Array) -> jax.Array:
    """int32[n]: the move slot of each robot's move ``x`` at local state ``idx``."""
    cand = jnp.asarray(space.move_cand)[idx]  # [n, D]
    ok = jnp.asarray(space.move_ok)[idx]
    return jnp.argmax(ok & (cand == x[:, None]), axis=1).astype(jnp.int32)


def _random_slot(space: ExactSpace, idx: jax.Array, key: jax.Array) -> jax.Array:
    ok = jnp.asarray(space.move_ok)[idx]
    return jax.random.categorical(key, jnp.where(ok, 0.0, -jnp.inf), axis=-1).astype(jnp.int32)


def _lattice_team(env: Environment, space: ExactSpace, key: jax.Array, episodes: int):
    """Anchors ``(idx [T, n], slot [T, n])`` of ``episodes`` lattice random-team episodes."""
    cand = jnp.asarray(space.move_cand)

    def act(state, k):
        idx = space.local_index(state)
        slot = _random_slot(space, idx, k)
        x = cand[idx, slot]
        return x, jnp.zeros((env.n_robots,), jnp.int32)

    ros = jax.jit(jax.vmap(lambda k: rollout(env, act, k)))(jax.random.split(key, episodes))
    idx = jax.vmap(jax.vmap(space.local_index))(ros.states)
    slot = jax.vmap(jax.vmap(lambda i, x: _slots(space, i, x)))(idx, ros.x)
    keep = np.asarray(ros.active)
    return np.asarray(idx)[keep], np.asarray(slot)[keep]


def _optimum_anchors(env: Environment, space: ExactSpace, result):
    """Anchors along the exact optimum's plan (its states are lattice states)."""
    ro = as_rollout(env, result)
    steps = result.steps
    idx = jax.vmap(space.local_index)(ro.states)[:steps]
    slot = jax.vmap(lambda i, x: _slots(space, i, x))(idx, jnp.asarray(ro.x)[:steps])
    return np.asarray(idx), np.asarray(slot)


def imitation_bound(
    env: Environment,
    *,
    optimum=None,
    episodes: int = 8,
    draws: int = 64,
    fit_steps: int = 0,
    key: jax.Array | None = None,
) -> ImitationBound:
    """Measure the best local imitation of ``y*`` on ``env`` (module docstring).

    Args:
        env: a task with an ``exact_space``.
        optimum: an ``OptimumResult`` of ``env`` whose plan adds anchors, or None.
        episodes: lattice random-team episodes giving anchors.
        draws: completions per anchor and robot (the anchor itself is one of them).
        fit_steps: if > 0, also fit ``eta``'s networks to every consistent completion by
            full-batch Adam for this many steps and report their accuracy on them.
        key: randomness of the episodes and completions.
    """
    key = jax.random.PRNGKey(0) if key is None else key
    space = exact_space(env)
    if space is None:
        raise ValueError(f"{type(env).__name__} has no exact space to measure on")
    k_team, k_draw, k_fit = jax.random.split(key, 3)
    idx, slot = _lattice_team(env, space, k_team, episodes)
    if optimum is not None:
        oi, os_ = _optimum_anchors(env, space, optimum)
        idx, slot = np.concatenate([oi, idx]), np.concatenate([os_, slot])
    n, p_local = env.n_robots, len(space.values)
    cand = jnp.asarray(space.move_cand)
    imitation = Imitation(env, ImitationConfig())

    def joint(i_, s_):
        state = space.make_state(i_)
        return state, cand[i_, s_]

    def per_anchor(i0, s0, k):
        state0, x0 = joint(i0, s0)
        inp0 = imitation.inputs(state0, x0)  # [n, d]
        seen = env.neighbours(state0) | jnp.eye(n, dtype=bool)  # [n, n]

        def completion(robot, kk):
            k1, k2 = jax.random.split(kk)
            redraw = ~seen[robot]
            i1 = jnp.where(redraw, jax.random.randint(k1, (n,), 0, p_local), i0)
            s1 = jnp.where(redraw, _random_slot(space, i1, k2), s0)
            state, x = joint(i1, s1)
            y = solve_guards(env, state, x)
            inp = imitation.inputs(state, x)[robot]
            ok = jnp.all(inp == inp0[robot])
            return state, x, y, ok

        def for_robot(robot, kr):
            keys = jax.random.split(kr, draws - 1)
            st, x, y, ok = jax.vmap(lambda kk: completion(robot, kk))(keys)
            y0 = solve_guards(env, state0, x0)
            ys = jnp.concatenate([y0[None, :], y])  # [draws, n]
            oks = jnp.concatenate([jnp.ones((1,), bool), ok])
            states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), state0, st)
            xs = jnp.concatenate([x0[None], x])
            counts = jnp.zeros((env.n_guards,)).at[ys[:, robot]].add(oks.astype(jnp.float32))
            best = jnp.argmax(counts).astype(jnp.int32)
            freq = counts[best] / counts.sum()
            alone = ys.at[:, robot].set(best)
            lost = jax.vmap(lambda s, a, y1, y2: env.utility(s, a, y1) - env.utility(s, a, y2))(
                states, xs, ys, alone
            )
            regret = jnp.sum(jnp.where(oks, lost, 0.0)) / oks.sum()
            return freq, regret, jnp.sum(counts > 0) > 1, (states, xs, ys[:, robot], oks)

        return jax.vmap(for_robot)(jnp.arange(n), jax.random.split(k, n))

    keys = jax.random.split(k_draw, len(idx))
    freq, regret, amb, samples = jax.jit(jax.vmap(per_anchor))(
        jnp.asarray(idx), jnp.asarray(slot), keys
    )
    freq, regret = np.asarray(freq, np.float64), np.asarray(regret, np.float64)
    trained = _fit(env, imitation, samples, fit_steps, k_fit) if fit_steps > 0 else None
    return ImitationBound(
        anchors=int(len(idx)),
        draws=draws,
        accuracy=float(freq.mean()),
        per_robot=tuple(float(v) for v in freq.mean(axis=0)),
        ambiguous=float(np.asarray(amb).mean()),
        regret=float(regret.sum(axis=1).mean()),
        trained_accuracy=trained,
    )


#: minibatch of the eta fit
FIT_BATCH = 4096


def _chunk(size: int) -> int:
    """A divisor of ``size`` near 4096 (evaluation in equal chunks)."""
    for c in range(min(size, 4096), 0, -1):
        if size % c == 0:
            return c
    return 1


def _fit(env, imitation: Imitation, samples, steps: int, key: jax.Array) -> float:
    """Accuracy of ``eta``'s robot-``i`` networks fitted to robot ``i``'s consistent
    completions (every robot's completions train its own network), on those completions, each
    (anchor, robot) weighing 1 as in the bound; minibatches draw completions uniformly."""
    states, xs, y_robot, oks = samples  # leading axes [A, n, draws]
    flat = jax.tree.map(lambda a: a.reshape(-1, *a.shape[3:]), states)
    xs = xs.reshape(-1, xs.shape[-1])
    robot = jnp.broadcast_to(jnp.arange(env.n_robots)[None, :, None], y_robot.shape).reshape(-1)
    # every (anchor, robot) weighs 1, shared by its consistent completions, as in the bound
    w = oks.astype(jnp.float32)
    w = (w / w.sum(axis=-1, keepdims=True)).reshape(-1)
    y_robot = y_robot.reshape(-1)
    opt = optax.adam(imitation.cfg.lr)

    size = int(y_robot.shape[0])

    def logits(params, rows):
        pick = jax.tree.map(lambda a: a[rows], flat)
        out = jax.vmap(lambda s, a: imitation.logits(params, s, a))(pick, xs[rows])  # [B, n, Y]
        return jnp.take_along_axis(out, robot[rows][:, None, None], axis=1)[:, 0]

    def loss(params, rows):
        logp = jax.nn.log_softmax(logits(params, rows), axis=-1)
        nll = -jnp.take_along_axis(logp, y_robot[rows][:, None], axis=-1)[:, 0]
        return jnp.sum(nll * w[rows]) / (jnp.sum(w[rows]) + 1e-12)

    @jax.jit
    def fit(key):
        k_init, k_rows = jax.random.split(key)
        params = imitation.init(k_init).params

        def body(carry, k):  # minibatches: a full batch would be draws x robots x anchors
            params, st = carry
            rows = jax.random.randint(k, (min(size, FIT_BATCH),), 0, size)
            upd, st = opt.update(jax.grad(loss)(params, rows), st, params)
            return (optax.apply_updates(params, upd), st), None

        carry = (params, opt.init(params))
        (params, _), _ = jax.lax.scan(body, carry, jax.random.split(k_rows, steps))
        chunks = jnp.arange(size).reshape(-1, _chunk(size))
        hit = jax.lax.map(
            lambda r: jnp.argmax(logits(params, r), axis=-1) == y_robot[r], chunks
        ).reshape(-1)
        return jnp.sum(hit * w) / jnp.sum(w)

    return float(fit(key))
