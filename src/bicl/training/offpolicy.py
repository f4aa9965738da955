"""The off-policy collection driver shared by Bi-CL, MADDPG and QMIX.

One iteration runs ``n_envs`` episodes in lock-step (a ``while_loop`` until every one has ended
or the horizon is reached); at every step it stores the transitions in the FIFO replay buffer and
performs one learner update, as in Algorithm 1. Steps of episodes that already ended are stored
with ``valid = False`` (the buffer takes fixed-size batches) and carry zero weight in every loss.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from bicl.envs.protocol import Environment, episode_over, step


def offpolicy_iteration(
    env: Environment,
    n_envs: int,
    gamma: float,
    buffer,
    state: Any,
    act: Callable[[Any, Any, jax.Array], tuple[jax.Array, jax.Array, dict]],
    learn: Callable[[Any, dict, jax.Array], tuple[Any, dict]],
    loss_names: tuple[str, ...],
    key: jax.Array,
    updates_per_step: int = 1,
) -> tuple[Any, dict]:
    """Run one batch of episodes with per-step learning.

    Args:
        state: learner state with fields ``buffer`` (flashbax state) and ``episode``.
        act: ``(state, env_state, key) -> (x, y, extra)`` for one env (vmapped here); ``extra``
            is stored in the transition (e.g. critic features, option indices, ``y*``).
        learn: ``(state, batch, key) -> (state, losses)`` on a sampled batch.
        loss_names: keys of ``losses`` (for zero-initialised accumulators).
        updates_per_step: learner updates after each lock-step env step (each on a fresh batch).
    """
    k_reset, k_loop = jax.random.split(key)
    s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
    zeros = {name: jnp.zeros(()) for name in loss_names}

    def cond(carry):
        _, _, over, t, *_ = carry
        return (t < env.max_steps) & ~jnp.all(over)

    def body(carry):
        st, s, over, t, ret, length, loss_sum, n_upd, k = carry
        k, k_act, k_learn = jax.random.split(k, 3)
        x, y, extra = jax.vmap(lambda es, kk: act(st, es, kk))(s, jax.random.split(k_act, n_envs))
        out = jax.vmap(lambda es, a, g: step(env, es, a, g))(s, x, y)
        shaped = out.reward + jax.vmap(lambda a, b: env.shaping(a, b, gamma))(s, out.next_state)
        valid = ~over
        transition = {
            "state": s,
            "x": x,
            "y": y,
            "reward": env.reward_scale * shaped,
            "next_state": out.next_state,
            "terminated": out.terminated,
            "valid": valid,
            **extra,
        }
        st = st.replace(buffer=buffer.add(st.buffer, transition))

        def do_learn(st_):
            def one(carry, k_u):
                st_u, acc = carry
                k_s, k_l = jax.random.split(k_u)
                st_u, ls = learn(st_u, buffer.sample(st_u.buffer, k_s).experience, k_l)
                return (st_u, {n: acc[n] + ls[n] / updates_per_step for n in loss_names}), None

            keys = jax.random.split(k_learn, updates_per_step)
            (st_, losses), _ = jax.lax.scan(one, (st_, zeros), keys)
            return st_, losses

        def skip(st_):
            return st_, zeros

        st, losses = jax.lax.cond(buffer.can_sample(st.buffer), do_learn, skip, st)
        learned = buffer.can_sample(st.buffer)
        loss_sum = {kname: loss_sum[kname] + losses[kname] for kname in loss_names}
        s = jax.tree.map(
            lambda a, b: jnp.where(valid.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
            out.next_state,
            s,
        )
        ret = ret + jnp.where(valid, out.reward, 0.0)
        length = length + valid
        over = over | jax.vmap(lambda es: episode_over(env, es))(out.next_state)
        return st, s, over, t + 1, ret, length, loss_sum, n_upd + learned, k

    over0 = jax.vmap(lambda es: episode_over(env, es))(s0)
    carry = (
        state,
        s0,
        over0,
        jnp.zeros((), jnp.int32),
        jnp.zeros(n_envs),
        jnp.zeros(n_envs, jnp.int32),
        zeros,
        jnp.zeros((), jnp.int32),
        k_loop,
    )
    st, _, _, _, ret, length, loss_sum, n_upd, _ = jax.lax.while_loop(cond, body, carry)
    st = st.replace(episode=st.episode + n_envs)
    metrics = {name: loss_sum[name] / jnp.maximum(n_upd, 1) for name in loss_names}
    metrics.update(train_return=ret.mean(), episode_length=length.mean().astype(jnp.float32))
    return st, metrics
