"""One step of experience: the masked step every rollout takes, and the transition it records.

Evaluation (:func:`bicl.rl.evaluation.rollout`), the reference teams
(:mod:`bicl.analysis.reference`) and
both collection loops (:mod:`bicl.rl.offpolicy`, :mod:`bicl.rl.onpolicy`) step
their environments through :func:`masked_step`, so an episode that has ended is frozen in the
same way everywhere (its state kept, its reward zero, nothing reset: the true final state is
never dropped). The collection loops store :class:`Transition`\\ s; the learners read their
fields by name.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bicl.tasks.protocol import Environment, Step, episode_over, shaping, step


@struct.dataclass
class MaskedStep:
    """What :func:`masked_step` returns for one env."""

    out: Step  # the raw step from the state before it (``out.next_state`` is never frozen)
    next_state: Any  # the state to continue from: ``out.next_state``, or the old one if over
    reward: jax.Array  # the unshaped task reward, 0 when the episode was already over
    live: jax.Array  # bool: this step belongs to the episode (it was not over before it)
    over: jax.Array  # bool: the episode is over after this step (terminated or truncated)


def masked_step(env: Environment, state: Any, over: jax.Array, x, y) -> MaskedStep:
    """One step of one env whose episode may already be over (``over``): then the state stays
    and the reward is zero, so fixed-length loops can run past an episode's end."""
    out = step(env, state, x, y)
    live = ~over
    nxt = jax.tree.map(lambda a, b: jnp.where(live, a, b), out.next_state, state)
    return MaskedStep(
        out=out,
        next_state=nxt,
        reward=jnp.where(live, out.reward, 0.0),
        live=live,
        over=over | episode_over(env, out.next_state),
    )


@struct.dataclass
class Transition:
    """One stored step of one env (leaves gain leading axes in buffers and batches).

    ``reward`` is the training reward (scaled, shaped); ``valid`` marks a step of the episode
    (a lock-step loop also stores the padding steps of episodes that already ended, with zero
    weight in every loss); ``ended`` marks the episode's last step (an n-step window stops
    there). ``extra`` is the acting learner's own record of its action (e.g. critic features
    or option indices), what its update reads back. ``discount`` is set on n-step samples
    (``gamma^m``, see :func:`bicl.rl.replay.nstep_transition`); ``None`` means one step.
    """

    state: Any
    x: jax.Array
    y: jax.Array
    reward: jax.Array
    next_state: Any
    terminated: jax.Array
    valid: jax.Array
    ended: jax.Array
    extra: Any = None
    discount: Any = None


def record(
    env: Environment,
    state: Any,
    x,
    y,
    ms: MaskedStep,
    extra: Any,
    gamma: float,
    bootstrap_truncation: bool = True,
) -> Transition:
    """The transition a collection loop stores for one env's :func:`masked_step` ``ms`` from
    ``state``: the training reward ``reward_scale * (r + shaping)``, and a time-limit end
    stored as terminal unless ``bootstrap_truncation``."""
    out = ms.out
    ended = out.terminated | out.truncated
    shaped = out.reward + shaping(env, state, out.next_state, out.terminated, gamma)
    return Transition(
        state=state,
        x=x,
        y=y,
        reward=env.reward_scale * shaped,
        next_state=out.next_state,
        terminated=out.terminated if bootstrap_truncation else ended,
        valid=ms.live,
        ended=ended,
        extra=extra,
    )


def template(env: Environment, x, y, extra: Any = None) -> Transition:
    """A zero transition with the shapes and dtypes a loop stores (initialises a buffer)."""
    s = env.reset(jax.random.PRNGKey(0))
    sample = Transition(
        state=s,
        x=x,
        y=y,
        reward=jnp.zeros((), jnp.float32),
        next_state=s,
        terminated=jnp.zeros((), bool),
        valid=jnp.zeros((), bool),
        ended=jnp.zeros((), bool),
        extra=extra,
    )
    return jax.tree.map(jnp.zeros_like, sample)
