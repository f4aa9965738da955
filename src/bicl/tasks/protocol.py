"""The one environment protocol of bicl.

An environment is an immutable pytree (``flax.struct.PyTreeNode``) holding its ``params``; all of
its methods are pure functions of a pytree ``state`` and can be jitted and vmapped. Bi-CL, every
baseline, the exact solvers, the evaluator and the adapters speak only to this interface, so a new
task is one file that subclasses :class:`Environment` and implements the abstract methods; the
optional capabilities (:class:`NaiveTeam`, :class:`ExactSolvable`, :class:`Drawable`,
:class:`NumpyReference`, :class:`Paddable`) are small protocols of their own.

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
from typing import Any, Protocol, runtime_checkable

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
    them (:class:`ExactSolvable`).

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

    def potential(self, state: Any) -> jax.Array:
        """Shaping potential ``phi(s)`` of a non-terminal state (default 0: no shaping); the
        training signal only, through :func:`shaping`. Make it 0 at the goal (e.g. minus the
        distance to go): a potential that only the terminal convention of :func:`shaping`
        zeroes gives the arrival step a large negative reward, which left early Bi-CL runs on
        the route stuck (`docs/quality.md`)."""
        return jnp.zeros((), jnp.float32)


# ---- optional capabilities ----------
# Each is a small protocol of its own. A task has one by defining its members (no base class
# needed: ``isinstance(env, NaiveTeam)`` checks them); without one it still trains, evaluates
# and reports, and the runner, the report and the CLI say what is absent (``docs/protocol.md``).


@runtime_checkable
class NaiveTeam(Protocol):
    """A naive reference team (``bicl reference``): ``n_naive_options`` variants (e.g.
    constant-speed levels), each moving by ``naive_moves``; its guards are chosen greedily."""

    @property
    def n_naive_options(self) -> int:
        """How many variants of the naive team exist (at least 1)."""
        ...

    def naive_moves(self, state: Any, option: jax.Array) -> jax.Array:
        """Moves of the naive team's variant ``option``."""
        ...


@runtime_checkable
class ExactSolvable(Protocol):
    """A finite lattice of per-robot local states and moves over which
    ``bicl.exact_optimum`` runs its backward induction (``docs/optimum.md``).

    Three optional members refine it, each with a default (:func:`exact_guard_env`,
    :func:`guard_value_bound`, :func:`dynamics_only`): ``exact_guard_env()``, an environment
    with the same optimal guard values and a smaller guard enumeration; ``guard_value_bound(
    state, x)``, a cheap upper bound on the best guards' utility and whether it is exact;
    ``dynamics_only()``, the instance with every observation-only parameter fixed (instances
    that differ only in those share one entry of the shipped optima table)."""

    def exact_space(self) -> ExactSpace:
        """The lattice (:class:`ExactSpace`)."""
        ...


@runtime_checkable
class Drawable(Protocol):
    """Draws one decentralised episode for the report. The built-in tasks keep their drawing
    in ``bicl.tasks.<task>.draw``, which the experiments layer finds by type."""

    def plot_execution(self, rollout: Any, path: Any, title: str) -> str | None:
        """Draw ``rollout`` (a ``bicl.rl.evaluation.Rollout``) to the image ``path``; return
        the report's heading for it (None: nothing drawn)."""
        ...


@runtime_checkable
class NumpyReference(Protocol):
    """The same task as a plain Python/NumPy Gymnasium env, the reference side of ``bicl
    bench env``. The built-in tasks keep theirs in ``bicl.tasks.<task>.reference``."""

    def reference_env(self, seed: int = 0) -> Any | None:
        """One environment whose ``reset()`` and ``step((moves, guards))`` follow the
        Gymnasium API and whose ``random_action(rng)`` draws actions as the benchmark's
        batched side does (None: no reference)."""
        ...


@runtime_checkable
class Paddable(Protocol):
    """Instances of one task brought to common array shapes, so a group's runs share one
    program (``docs/training.md``); without it a group shares a program only when its
    instances already agree in every shape."""

    def padded_to(self, group: Sequence[Environment]) -> Environment:
        """This instance at the common shapes of ``group`` (this one among them), with the
        same dynamics and rewards."""
        ...


def naive_options(env: Environment) -> int:
    """How many naive-team variants ``env`` has (0: no naive team)."""
    return env.n_naive_options if isinstance(env, NaiveTeam) else 0


def exact_space(env: Environment) -> ExactSpace | None:
    """``env``'s exact lattice, or None: the task has no exact optimum."""
    return env.exact_space() if isinstance(env, ExactSolvable) else None


def exact_guard_env(env: Environment) -> Environment:
    """The environment the exact optimum solves the lower level on (default ``env``)."""
    own = getattr(env, "exact_guard_env", None)
    return own() if own is not None else env


def guard_value_bound(env: Environment, state: Any, x: jax.Array):
    """``env``'s ``(bound, exact)`` on the best guards' utility, or None (no bound).
    Traceable (jit, vmap)."""
    own = getattr(env, "guard_value_bound", None)
    return own(state, x) if own is not None else None


def dynamics_only(env: Environment) -> Environment:
    """``env`` with its observation-only parameters fixed (default: ``env``, every parameter
    counts)."""
    own = getattr(env, "dynamics_only", None)
    return own() if own is not None else env


def padded_to(env: Environment, group: Sequence[Environment]) -> Environment:
    """``env`` at the group's common shapes (unchanged without :class:`Paddable`)."""
    return env.padded_to(group) if isinstance(env, Paddable) else env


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
