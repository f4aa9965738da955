"""Decentralised and optimiser-assisted evaluation rollouts, shared by every algorithm.

A policy is a function ``act(state, key) -> (x, y)`` over the environment protocol. Returns are
undiscounted, unshaped, goal bonus included (the quantity ``bicl reference`` reports).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
from flax import struct

from bicl.rl.transition import masked_step
from bicl.tasks.protocol import Environment, episode_over

Policy = Callable[[Any, jax.Array], tuple[jax.Array, jax.Array]]


@struct.dataclass
class Rollout:
    """One episode, padded to ``max_steps``; ``active[t]`` marks real steps."""

    ret: jax.Array
    length: jax.Array
    states: Any  # states before each step, stacked on axis 0
    x: jax.Array
    y: jax.Array
    reward: jax.Array
    active: jax.Array
    arrived: jax.Array  # every robot arrived at the end


def rollout(env: Environment, act: Policy, key: jax.Array) -> Rollout:
    """Roll one episode of ``act`` to termination or truncation (a lax.scan of max_steps)."""
    k_reset, k_run = jax.random.split(key)
    s0 = env.reset(k_reset)

    def body(carry, k):
        s, over = carry
        x, y = act(s, k)
        ms = masked_step(env, s, over, x, y)
        return (ms.next_state, ms.over), (s, x, y, ms.reward, ms.live)

    (s_end, _), (states, x, y, r, live) = jax.lax.scan(
        body, (s0, episode_over(env, s0)), jax.random.split(k_run, env.max_steps)
    )
    return Rollout(
        ret=r.sum(),
        length=live.sum(),
        states=states,
        x=x,
        y=y,
        reward=r,
        active=live,
        arrived=env.done(s_end),
    )


def evaluate(env: Environment, act: Policy, key: jax.Array, episodes: int = 30) -> jax.Array:
    """Mean return of ``act`` over ``episodes`` independent executions (vmapped)."""
    rets = jax.vmap(lambda k: rollout(env, act, k).ret)(jax.random.split(key, episodes))
    return rets.mean()
