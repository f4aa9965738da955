"""Where the return is lost: a learned episode beside the exact optimum's (``docs/quality.md``).

The functions here work on plain NumPy arrays and return new values; ``bicl compare``
(:mod:`bicl.commands.compare`) does the loading, rolling out, printing and drawing.

* :func:`episode_from_rollout` turns an :class:`bicl.rl.evaluation.Rollout` into an
  :class:`Episode`: its real steps only, and the per-robot leaves of the state pytree
  (:func:`robot_leaves`: the arrays shaped ``[n_robots, ...]``, e.g. the route's ``pos`` or the
  graph's ``node``), so nothing here knows a task.
* :func:`compare_rewards` lines two reward sequences up step by step: cumulative returns and
  their difference (first minus second), and where that difference opens up.
* :func:`observations` gives each robot's observation along a rollout, and
  :func:`executability` checks whether a memoryless decentralised policy could play a plan:
  two steps that show a robot exactly the same observation but need different moves or guards
  from it cannot both be played by a function of that observation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import numpy as np

from bicl.rl.features import guard_inputs
from bicl.tasks.protocol import Environment

#: per-step reward differences at or below this are float32 rounding, not a loss
REWARD_TOL = 1e-5


# --------------------------------------------------------------------------------------------
# episodes as plain arrays


def robot_leaves(states: Any, n_robots: int, batch_dims: int = 0) -> dict[str, np.ndarray]:
    """The leaves of a state pytree that hold one entry per robot, by name.

    A leaf counts when its axis ``batch_dims`` has length ``n_robots`` (``batch_dims = 1`` for
    states stacked over time: ``[T, n, ...]``); scalars such as a step counter are left out.
    Names are the leaves' paths (``"pos"``, ``"node"``; nested fields joined by ``.``).
    """
    out: dict[str, np.ndarray] = {}
    flat, _ = jax.tree_util.tree_flatten_with_path(states)
    for path, leaf in flat:
        a = np.asarray(leaf)
        if a.ndim > batch_dims and a.shape[batch_dims] == n_robots:
            name = jax.tree_util.keystr(path).lstrip(".").replace("['", "").replace("']", "")
            out[name or "state"] = a
    return out


@dataclasses.dataclass(frozen=True)
class Episode:
    """One episode's real steps: ``where[name]`` is ``[T + 1, n, ...]`` (each per-robot state
    leaf before every step, then after the last), ``x`` and ``y`` the ``[T, n]`` moves and
    guards, ``reward`` the ``[T]`` unshaped rewards (utility + goal bonus)."""

    where: dict[str, np.ndarray]
    x: np.ndarray
    y: np.ndarray
    reward: np.ndarray

    @property
    def steps(self) -> int:
        """Number of steps played."""
        return int(self.reward.shape[0])

    @property
    def team_return(self) -> float:
        """Sum of the rewards (exactly rounded)."""
        return math.fsum(float(r) for r in self.reward)


def episode_from_rollout(env: Environment, rollout: Any) -> Episode:
    """The real steps of a (single, unbatched) rollout, with the state after the last one."""
    length = int(rollout.length)
    states = jax.tree.map(np.asarray, jax.device_get(rollout.states))
    x = np.asarray(rollout.x)[:length]
    if length:
        last = jax.tree.map(lambda a: a[length - 1], states)
        after = jax.device_get(env.transition(last, x[-1]))
        seq = jax.tree.map(
            lambda a, b: np.concatenate([a[:length], np.asarray(b)[None]]), states, after
        )
    else:  # over at reset: the one state
        seq = jax.tree.map(lambda a: a[:1], states)
    return Episode(
        where=robot_leaves(seq, env.n_robots, batch_dims=1),
        x=x,
        y=np.asarray(rollout.y)[:length],
        reward=np.asarray(rollout.reward, np.float64)[:length],
    )


def format_value(v: Any) -> str:
    """A short text for one robot's entry: integers as such, reals to 2 decimals, arrays as
    lists of those."""
    a = np.asarray(v)
    if a.ndim:
        return "[" + ", ".join(format_value(e) for e in a) + "]"
    if a.dtype.kind in "iub":
        return str(int(a))
    f = float(a)
    return str(int(f)) if f == int(f) else f"{f:.2f}"


def describe_robot(where: dict[str, np.ndarray], t: int, i: int) -> str:
    """Robot ``i``'s state at step ``t``: the leaf's value alone when there is one leaf
    (``"12"``), else ``"name=value"`` pairs."""
    if len(where) == 1:
        return format_value(next(iter(where.values()))[t, i])
    return ", ".join(f"{k}={format_value(a[t, i])}" for k, a in where.items())


# --------------------------------------------------------------------------------------------
# returns side by side


@dataclasses.dataclass(frozen=True)
class RewardComparison:
    """Two episodes' rewards on a common step axis (the shorter one earns 0 once it is over):
    per-step ``a_reward``, ``b_reward``, cumulative ``a_cum``, ``b_cum`` and ``cum_diff = a_cum -
    b_cum`` (optimum minus learned, as ``bicl compare`` passes them)."""

    a_reward: np.ndarray
    b_reward: np.ndarray
    a_cum: np.ndarray
    b_cum: np.ndarray
    cum_diff: np.ndarray

    @property
    def step_diff(self) -> np.ndarray:
        """Per-step difference ``a - b``."""
        return self.a_reward - self.b_reward

    @property
    def total(self) -> float:
        """Final cumulative difference (``a``'s return minus ``b``'s)."""
        return float(self.cum_diff[-1]) if len(self.cum_diff) else 0.0

    def first_step(self, tol: float = REWARD_TOL) -> int | None:
        """First step whose rewards differ by more than ``tol``, or None."""
        hit = np.flatnonzero(np.abs(self.step_diff) > tol)
        return int(hit[0]) if len(hit) else None

    def half_step(self) -> int | None:
        """First step by which the cumulative difference reaches half of its final value
        (None unless ``b`` ends behind)."""
        if self.total <= REWARD_TOL:
            return None
        return int(np.flatnonzero(self.cum_diff >= self.total / 2)[0])

    def peak(self) -> tuple[int, float] | None:
        """(step, value) of the largest cumulative difference, or None for empty episodes."""
        if not len(self.cum_diff):
            return None
        t = int(np.argmax(self.cum_diff))
        return t, float(self.cum_diff[t])

    def largest(self, k: int = 3) -> list[tuple[int, float]]:
        """The ``k`` steps where ``b`` loses most against ``a`` (step, difference), largest
        first; only steps with a loss beyond rounding."""
        d = self.step_diff
        order = np.argsort(-d, kind="stable")[:k]
        return [(int(t), float(d[t])) for t in order if d[t] > REWARD_TOL]

    def summary(self) -> dict:
        """JSON-ready numbers: returns, final difference and where it opens up."""
        peak = self.peak()
        return {
            "optimum_return": float(self.a_cum[-1]) if len(self.a_cum) else 0.0,
            "learned_return": float(self.b_cum[-1]) if len(self.b_cum) else 0.0,
            "cumulative_difference": self.total,
            "first_differing_step": self.first_step(),
            "half_difference_step": self.half_step(),
            "peak_difference": None if peak is None else {"step": peak[0], "difference": peak[1]},
            "largest_losses": [{"step": t, "difference": d} for t, d in self.largest()],
        }


def compare_rewards(a_reward: Any, b_reward: Any) -> RewardComparison:
    """Line two reward sequences up (the shorter padded with zeros: an episode that is over
    earns nothing) and accumulate them."""
    a = np.asarray(a_reward, np.float64)
    b = np.asarray(b_reward, np.float64)
    steps = max(len(a), len(b))
    a = np.pad(a, (0, steps - len(a)))
    b = np.pad(b, (0, steps - len(b)))
    a_cum, b_cum = np.cumsum(a), np.cumsum(b)
    return RewardComparison(a, b, a_cum, b_cum, a_cum - b_cum)


# --------------------------------------------------------------------------------------------
# executability of a plan from local observations


@dataclasses.dataclass(frozen=True)
class Collision:
    """Robot ``robot`` sees the same observation at ``steps = (a, b)`` but the plan needs
    ``moves = (x_a, x_b)`` and ``guards = (y_a, y_b)`` from it there; ``differs`` says which
    of the two clash (``"move"``, ``"guard"`` or ``"move and guard"``)."""

    robot: int
    steps: tuple[int, int]
    moves: tuple[Any, Any]
    guards: tuple[int, int]
    differs: str

    def describe(self) -> str:
        """One line, e.g. ``robot 1, steps 3 and 7: move 1 vs 0``."""
        parts = []
        if "move" in self.differs:
            parts.append(f"move {format_value(self.moves[0])} vs {format_value(self.moves[1])}")
        if "guard" in self.differs:
            parts.append(f"guard {self.guards[0]} vs {self.guards[1]}")
        a, b = self.steps
        return f"robot {self.robot}, steps {a} and {b}: " + ", ".join(parts)

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "robot": self.robot,
            "steps": list(self.steps),
            "moves": [np.asarray(m).tolist() for m in self.moves],
            "guards": list(self.guards),
            "differs": self.differs,
        }


@dataclasses.dataclass(frozen=True)
class Executability:
    """Result of :func:`executability`: every collision, over ``robot_steps`` robot-steps."""

    collisions: tuple[Collision, ...]
    robot_steps: int

    @property
    def executable(self) -> bool:
        """No collision: some memoryless decentralised policy plays the plan."""
        return not self.collisions

    def summary(self) -> str:
        """``executable from local observations: yes, 0 collisions over 45 robot-steps``."""
        word = "yes" if self.executable else "no"
        return (
            f"executable from local observations: {word}, {len(self.collisions)} collisions "
            f"over {self.robot_steps} robot-steps"
        )

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "executable": self.executable,
            "n_collisions": len(self.collisions),
            "robot_steps": self.robot_steps,
            "collisions": [c.to_dict() for c in self.collisions],
        }


def observations(env: Environment, rollout: Any) -> tuple[np.ndarray, np.ndarray]:
    """Each robot's observation ``env.observe(s_t)`` at every real step of a rollout, and what
    Bi-CL's imitation policy chooses a guard from there (the observation plus the robot's own
    and its neighbours' moves, ``learners.features.guard_inputs``): ``[T, n, d]`` each."""
    import jax.numpy as jnp

    def one(s, x):
        return env.observe(s), guard_inputs(env, s, x)

    obs, gobs = jax.vmap(one)(rollout.states, jnp.asarray(rollout.x))
    steps = int(rollout.length)
    return np.asarray(obs)[:steps], np.asarray(gobs)[:steps]


def _same(values: np.ndarray) -> np.ndarray:
    """bool[T, T]: which steps carry exactly equal entries (``values`` is ``[T, ...]``)."""
    v = values.reshape(values.shape[0], -1)
    return np.all(v[:, None, :] == v[None, :, :], axis=-1)


def executability(obs: Any, x: Any, y: Any, guard_obs: Any = None) -> Executability:
    """Whether a plan can be played by a memoryless policy of each robot's local information.

    Args:
        obs: ``[T, n, d]``, each robot's observation at every step of the plan.
        x: ``[T, n]`` (or ``[T, n, ...]``) the plan's moves; y: ``[T, n]`` its guards.
        guard_obs: ``[T, n, d']``, what the guard is chosen from, when it is more than ``obs``
            (Bi-CL's imitation policy also sees its own and its neighbours' moves); default
            ``obs``.

    Returns:
        Every pair of steps ``a < b`` at which robot ``i`` sees exactly equal observations
        (``==`` on every entry) but the plan needs a different move, or sees an equal
        ``guard_obs`` but needs a different guard.
    """
    obs, x, y = np.asarray(obs), np.asarray(x), np.asarray(y)
    gobs = obs if guard_obs is None else np.asarray(guard_obs)
    steps, n = y.shape[:2]
    found = []
    for i in range(n):
        move_clash = _same(obs[:, i]) & ~_same(x[:, i])
        guard_clash = _same(gobs[:, i]) & ~_same(y[:, i])
        for a, b in zip(*np.nonzero(np.triu(move_clash | guard_clash, k=1)), strict=True):
            kind = [w for w, c in (("move", move_clash), ("guard", guard_clash)) if c[a, b]]
            found.append(
                Collision(
                    robot=i,
                    steps=(int(a), int(b)),
                    moves=(x[a, i].tolist(), x[b, i].tolist()),
                    guards=(int(y[a, i]), int(y[b, i])),
                    differs=" and ".join(kind),
                )
            )
    return Executability(tuple(found), robot_steps=int(steps * n))
