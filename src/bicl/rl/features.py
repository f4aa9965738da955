"""Encodings of moves for network inputs, decided by the protocol's move space."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from bicl.tasks.protocol import ContinuousMoves, Environment


def move_feature_dim(env: Environment) -> int:
    """Width of one robot's move encoding."""
    space = env.move_space
    return 1 if isinstance(space, ContinuousMoves) else space.n


def move_features(env: Environment, x: jax.Array) -> jax.Array:
    """float[n, f]: continuous moves scaled to [-1, 1]; discrete moves one-hot."""
    space = env.move_space
    if isinstance(space, ContinuousMoves):
        scale = jnp.maximum(jnp.abs(space.low), jnp.abs(space.high))
        return (jnp.clip(x, space.low, space.high) / scale)[:, None].astype(jnp.float32)
    return jax.nn.one_hot(x, space.n, dtype=jnp.float32)


def local_move_context(env: Environment, state, x: jax.Array) -> jax.Array:
    """float[n, (n + 1) f]: robot i's own move and its neighbours' moves ``x^{N_i}`` (others
    zeroed), the extra input of the imitation policy ``eta^i(o^i, x^{N_i})``."""
    f = move_features(env, x)  # [n, f]
    nb = env.neighbours(state)  # [n, n]
    seen = jnp.where(nb[:, :, None], f[None, :, :], 0.0).reshape(env.n_robots, -1)
    return jnp.concatenate([f, seen], axis=1)


def guard_inputs(env: Environment, state, x: jax.Array) -> jax.Array:
    """float[n, obs_dim + (n + 1) f]: what robot i's guard is chosen from, ``(o^i, x^i,
    x^{N_i})``: its observation plus :func:`local_move_context`."""
    return jnp.concatenate([env.observe(state), local_move_context(env, state, x)], axis=1)


def on_off_auto(choice: str, auto: bool, what: str) -> bool:
    """A switch set to ``on``, ``off`` or ``auto`` (then ``auto`` decides), e.g.
    ``qmix.layer_norm`` or ``ppo.value_time``; anything else is a ``ValueError``."""
    if choice not in ("auto", "on", "off"):
        raise ValueError(f"{what} must be auto, on or off, got {choice!r}")
    return choice == "on" or (choice == "auto" and auto)


def critic_state(env: Environment, state, with_time: bool) -> jax.Array:
    """float[state_dim]: ``state_vector`` for a centralised value function, its time entry
    (``env.time_feature``) zeroed unless ``with_time``. Zeroing rather than dropping keeps the
    input width, so a zeroed entry simply carries no gradient."""
    v = env.state_vector(state)
    if with_time or env.time_feature is None:
        return v
    return v.at[env.time_feature].set(0.0)
