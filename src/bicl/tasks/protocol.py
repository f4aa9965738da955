"""The one environment protocol of bicl.

An environment is an immutable pytree (``flax.struct.PyTreeNode``) holding its ``params``; all of
its methods are pure functions of a pytree ``state`` and can be jitted and vmapped. Bi-CL, every
baseline, the exact solvers, the evaluator and the adapters speak only to this interface, so a new
task is one file that subclasses :class:`Environment` and implements the abstract methods.

Conventions (``n`` robots, ``Y`` guard options, ``X`` discrete moves):

* a robot's action is ``(move x^i, guard y^i)``; the move drives ``transition``, the guard only
  changes ``utility``;
* guard index ``0`` is "no guard" and is always feasible; indices ``1..Y-1`` are task-defined;
* arrays are shaped ``[n, ...]``; the team reward ``utility`` excludes the one-time goal bonus,
  which ``goal_bonus(state, next_state)`` pays on the step where the whole team arrives;
* episodes end when ``done`` (all arrived) or ``truncated`` (``t >= max_steps``); after that, the
  rollout helpers add nothing (no auto-reset inside an episode, no lost terminal observation).
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class ContinuousMoves:
    """Move ``x^i`` is a real number in ``[low, high]`` (one per robot)."""

    low: float
    high: float


@struct.dataclass
class DiscreteMoves:
    """Move ``x^i`` is an index in ``[0, n)``, restricted by ``Environment.move_mask``."""

    n: int = struct.field(pytree_node=False)


@dataclasses.dataclass(frozen=True)
class ExactSpace:
    """A task's per-robot local states and moves, as the exact optimum's dynamic programme sees
    them (``Environment.exact_space``).

    ``move_cand[v, k]`` is move slot ``k`` of a robot in local state ``v`` and ``move_ok[v, k]``
    whether it exists (slot 0 always does). ``make_state`` (int[n] local indices -> env state)
    and ``local_index`` (env state -> int[n]) are JAX-traceable. The reset state must map to
    local indices (a deterministic start on the lattice).
    """

    values: np.ndarray  # [P] per-robot local state values (for the trajectory)
    move_cand: np.ndarray  # [P, D]
    move_ok: np.ndarray  # bool[P, D]
    make_state: Callable[[jax.Array], Any]
    local_index: Callable[[Any], jax.Array]
    action_set: str


class Environment(struct.PyTreeNode, abc.ABC):
    """Abstract base class of every bicl task. Subclasses add a ``params`` field."""

    def __init_subclass__(cls, **kwargs):
        # tasks once gave a ``shaping(state, next_state, gamma)`` method; nothing calls it now,
        # so such a task would train unshaped without a word
        if "shaping" in cls.__dict__:
            raise TypeError(
                f"{cls.__name__} defines shaping(); tasks now give potential(state) and the "
                "shared bicl.tasks.protocol.shaping builds F = gamma phi(s') - phi(s) "
                "(docs/protocol.md)"
            )
        super().__init_subclass__(**kwargs)

    # ---- static description ----------
    @property
    @abc.abstractmethod
    def n_robots(self) -> int:
        """Team size ``n``."""

    @property
    @abc.abstractmethod
    def n_guards(self) -> int:
        """Number of guard options ``Y`` including 0 = none."""

    @property
    def guard_options_bound(self) -> int:
        """Upper bound on feasible guard options of one robot in any state (incl. none).

        The exact lower-level solver enumerates this many options per robot, so a tight bound
        makes it fast. Defaults to ``n_guards``.
        """
        return self.n_guards

    @property
    @abc.abstractmethod
    def move_space(self) -> ContinuousMoves | DiscreteMoves:
        """The per-robot move space."""

    @property
    @abc.abstractmethod
    def max_steps(self) -> int:
        """Episode horizon (truncation)."""

    @property
    @abc.abstractmethod
    def obs_dim(self) -> int:
        """Length of one robot's local observation."""

    @property
    @abc.abstractmethod
    def state_dim(self) -> int:
        """Length of the global state vector given to centralised critics and mixers."""

    @property
    def time_feature(self) -> int | None:
        """Index of the elapsed-time entry (e.g. ``t / max_steps``) in ``state_vector``, if any.

        A value function that bootstraps through time-limit ends treats the task as
        time-unaware (Pardo et al., 2018), so it may blank this entry.
        """
        return None

    @property
    def reward_scale(self) -> float:
        """Factor applied to rewards for learning only (reported returns are unscaled)."""
        return 1.0

    # ---- dynamics ----------
    @abc.abstractmethod
    def reset(self, key: jax.Array) -> Any:
        """Initial state."""

    @abc.abstractmethod
    def transition(self, state: Any, x: jax.Array) -> Any:
        """``s' = T(s, x)``; increments the step counter. Depends on the move only."""

    @abc.abstractmethod
    def utility(self, state: Any, x: jax.Array, y: jax.Array) -> jax.Array:
        """Team reward ``U(s, x, y)`` of one step, excluding the goal bonus."""

    @abc.abstractmethod
    def guard_mask(self, state: Any, x: jax.Array) -> jax.Array:
        """bool[n, Y]: feasible guards given the state and the moves; column 0 is always True."""

    def move_mask(self, state: Any) -> jax.Array:
        """bool[n, X]: valid discrete moves. Only for ``DiscreteMoves`` tasks."""
        raise TypeError(f"{type(self).__name__} has continuous moves; it has no move_mask")

    @abc.abstractmethod
    def arrived(self, state: Any) -> jax.Array:
        """bool[n]: robots at their target."""

    def done(self, state: Any) -> jax.Array:
        """Team terminal: every robot arrived."""
        return jnp.all(self.arrived(state))

    @abc.abstractmethod
    def truncated(self, state: Any) -> jax.Array:
        """The horizon was reached without termination."""

    @abc.abstractmethod
    def goal_bonus(self, state: Any, next_state: Any) -> jax.Array:
        """One-time bonus paid on the step where the whole team arrives."""

    # ---- observation ----------
    @abc.abstractmethod
    def neighbours(self, state: Any) -> jax.Array:
        """bool[n, n]: ``[i, j]`` is True when robot i observes robot j (diagonal False)."""

    @abc.abstractmethod
    def observe(self, state: Any) -> jax.Array:
        """float[n, obs_dim]: local observations; unobserved robots are zeroed and masked."""

    @abc.abstractmethod
    def state_vector(self, state: Any) -> jax.Array:
        """float[state_dim]: the global state for centralised training."""

    # ---- optional capabilities ----------
    # A task without one still trains, evaluates and reports: the runner, the report and the
    # CLI check these members and say what is absent (``docs/protocol.md``).

    @property
    def n_naive_options(self) -> int:
        """How many variants of the naive reference team exist (e.g. constant-speed levels);
        0 (the default) means the task defines no naive team."""
        return 0

    @property
    def has_naive_team(self) -> bool:
        """Whether the naive reference team (``naive_moves``) exists."""
        return self.n_naive_options > 0

    def naive_moves(self, state: Any, option: jax.Array) -> jax.Array:
        """Moves of the naive team's variant ``option`` (its guards are chosen greedily)."""
        raise NotImplementedError(f"{type(self).__name__} defines no naive reference team")

    def exact_space(self) -> ExactSpace | None:
        """The per-robot local states and moves over which ``bicl.exact_optimum`` runs its
        backward induction, or None (the default): the task has no exact optimum."""
        return None

    def exact_guard_env(self) -> Environment:
        """An environment with the same optimal guard values whose guard enumeration is
        smaller (guards that cannot change ``utility`` dropped); the exact optimum solves the
        lower level on it. Default: the task itself."""
        return self

    def guard_value_bound(self, state: Any, x: jax.Array) -> tuple[jax.Array, jax.Array] | None:
        """``(bound, exact)``: a cheap upper bound on ``max_y utility(state, x, y)`` and whether
        it is that maximum, or None (the default): no bound. With one, the exact optimum runs
        the exact guard enumeration only for the pairs whose bound could still decide a
        backup (``docs/optimum.md``). Traceable (jit, vmap)."""
        del state, x
        return None

    def plot_execution(self, rollout: Any, path: Any, title: str) -> str | None:
        """Draw one decentralised episode (an ``evaluation.Rollout``) to the image ``path``
        and return the report's heading for it, or None (the default): no drawing."""
        return None

    def dynamics_only(self) -> Environment:
        """The same instance with every parameter that only changes what robots observe set
        to one fixed value. Observations do not enter the centralised optimum, so instances
        that differ only in them share one entry of the shipped optima table
        (``bicl.analysis.optimum.params_digest``). Default: the task itself (every parameter
        counts)."""
        return self

    def padded_to(self, group: Sequence[Environment]) -> Environment:
        """This instance brought to the common array shapes of ``group`` (instances of the same
        task, this one among them) without changing its dynamics or rewards, so the group's
        runs can share one program (``docs/training.md``). Default: unchanged, so a group
        shares a program only when its instances already agree in every shape."""
        del group
        return self

    def reference_env(self, seed: int = 0) -> Any | None:
        """The same task as a plain Python/NumPy Gymnasium env (one environment, Python loops
        over robots), the reference side of ``bicl bench env`` (`docs/protocol.md`): its
        ``reset()`` and ``step((moves, guards))`` follow the Gymnasium API and its
        ``random_action(rng)`` draws actions as the benchmark's batched side does; or None (the
        default): no reference, so no env benchmark."""
        return None

    def potential(self, state: Any) -> jax.Array:
        """Shaping potential ``phi(s)`` of a non-terminal state (default 0: no shaping); the
        training signal only, through :func:`shaping`. Make it 0 at the goal (e.g. minus the
        distance to go): a potential that only the terminal convention of :func:`shaping`
        zeroes gives the arrival step a large negative reward, which left early Bi-CL runs on
        the route stuck (`docs/quality.md`)."""
        return jnp.zeros((), jnp.float32)


@struct.dataclass
class Step:
    """Outcome of one environment step taken by :func:`step`."""

    next_state: Any
    reward: jax.Array  # U(s, x, y) + goal bonus: the unshaped task reward
    utility: jax.Array  # U(s, x, y) alone
    terminated: jax.Array  # all robots arrived at next_state
    truncated: jax.Array  # horizon reached at next_state without termination


def shaping(
    env: Environment, state: Any, next_state: Any, terminated: jax.Array, gamma: float
) -> jax.Array:
    """Potential-based shaping ``F = gamma * phi(s') - phi(s)``, with ``phi = 0`` at a
    terminal ``s'`` (Ng et al. 1999): the shaped discounted return of every episode that ends
    at the goal is then the unshaped one minus ``phi(s_0)``, whatever step it ends on, so
    shaping cannot change which policy is best (`docs/environments.md`)."""
    nxt = jnp.where(terminated, 0.0, env.potential(next_state))
    return gamma * nxt - env.potential(state)


def step(env: Environment, state: Any, x: jax.Array, y: jax.Array) -> Step:
    """One step of the task: transition on the move, reward on move and guard."""
    u = env.utility(state, x, y)
    nxt = env.transition(state, x)
    term = env.done(nxt)
    return Step(
        next_state=nxt,
        reward=u + env.goal_bonus(state, nxt),
        utility=u,
        terminated=term,
        truncated=jnp.logical_and(env.truncated(nxt), jnp.logical_not(term)),
    )


def episode_over(env: Environment, state: Any) -> jax.Array:
    """True once an episode has terminated or been truncated."""
    return jnp.logical_or(env.done(state), env.truncated(state))
