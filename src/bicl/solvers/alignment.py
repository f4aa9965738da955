"""Alignment penalty and its schedule (paper eq. (7)-(8), `docs/glossary.md`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def alignment_penalty(eta_probs: jax.Array, y: jax.Array) -> jax.Array:
    """``H_i = E_{yhat ~ eta^i} ||e(y^i) - e(yhat)||^2`` with one-hot ``e``: ``2 (1 - p(y^i))``.

    ``eta_probs`` is float[..., Y] and ``y`` int[...]; returns float[...] (per robot).
    """
    p = jnp.take_along_axis(eta_probs, y[..., None].astype(jnp.int32), axis=-1)[..., 0]
    return 2.0 * (1.0 - p)


def penalty_schedule(
    episode: jax.Array | int, c: float, penalty_rate: float = 2e-3, h: float = 3000.0
) -> jax.Array:
    """``c_k = c / (1 + exp(-penalty_rate (k - h)))``; ``c = 0`` gives exactly 0."""
    k = jnp.asarray(episode, jnp.float32)
    return c * jax.nn.sigmoid(penalty_rate * (k - h))
