"""The on-policy collection driver (MAPPO): ``n_envs`` whole episodes, then one learner update.

Episodes are rolled in lock-step by a fixed-length ``lax.scan`` over ``max_steps`` with an
``active`` mask (no auto-reset: once an episode ends its env is frozen and its later steps are
padding with ``valid = False``). Every step records whether ``s_{t+1}`` is terminal (no
bootstrap) and whether the episode ended there (terminated or truncated), so the learner can
bootstrap through time-limit ends and stop its advantage recursion at episode ends. An
iteration counts episodes exactly as the off-policy driver does: ``episode += n_envs``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from bicl.rl.transition import Transition, masked_step, record
from bicl.tasks.protocol import Environment, episode_over


class OnPolicyLoop:
    """One iteration: collect ``n_envs`` episodes with ``act``, then ``learn`` on them.

    Args:
        act: ``(state, env_state, key) -> (x, y, extra)`` for one env (vmapped here); ``extra``
            is stored in the trajectory (e.g. sampled action records and log-probabilities).
        learn: ``(state, trajectory, key) -> (state, metrics)``; the trajectory is a
            :class:`~bicl.rl.transition.Transition` of time-major arrays ``[max_steps, n_envs,
            ...]``: ``reward`` is the scaled, shaped training reward, ``valid`` marks the steps
            of each episode and ``extra`` holds what ``act`` returned.
        bootstrap_truncation: if False, a time-limit end is recorded as terminal.
        noise_period: ``1``: ``act`` gets one fresh key per step and nothing else; ``k > 1``:
            ``act`` also gets ``noise_key``, the same for ``k`` consecutive steps of an env's
            episode (``0``: for the whole episode), for temporally correlated exploration.
    """

    def __init__(
        self,
        env: Environment,
        n_envs: int,
        gamma: float,
        act: Callable[[Any, Any, jax.Array], tuple[jax.Array, jax.Array, dict]],
        learn: Callable[[Any, dict, jax.Array], tuple[Any, dict]],
        bootstrap_truncation: bool = True,
        noise_period: int = 1,
    ):
        if noise_period < 0:
            raise ValueError(f"noise_period must be >= 0, got {noise_period}")
        self.env, self.n_envs, self.gamma = env, n_envs, gamma
        self.act, self.learn = act, learn
        self.bootstrap_truncation = bootstrap_truncation
        self.noise_period = noise_period

    def collect(self, state: Any, key: jax.Array) -> tuple[Transition, jax.Array, jax.Array]:
        """Roll ``n_envs`` episodes of ``act``: ``(trajectory, returns [E], lengths [E])``;
        returns are unshaped, unscaled task returns (what evaluation reports)."""
        env, gamma = self.env, self.gamma
        k_reset, k_run = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, self.n_envs))
        over0 = jax.vmap(lambda es: episode_over(env, es))(s0)
        period = self.noise_period
        if period != 1:  # one noise key per env and episode, refreshed every `period` steps
            ep_keys = jax.random.split(jax.random.fold_in(key, 1), self.n_envs)

        def body(carry, inp):
            s, over = carry
            k, t = inp
            keys = jax.random.split(k, self.n_envs)
            if period == 1:
                x, y, extra = jax.vmap(lambda es, kk: self.act(state, es, kk))(s, keys)
            else:
                block = t // period if period > 0 else 0
                noise = jax.vmap(lambda ek: jax.random.fold_in(ek, block))(ep_keys)
                x, y, extra = jax.vmap(lambda es, kk, nk: self.act(state, es, kk, nk))(
                    s, keys, noise
                )
            ms = jax.vmap(lambda es, o, a, g: masked_step(env, es, o, a, g))(s, over, x, y)
            boot = self.bootstrap_truncation
            stored = jax.vmap(lambda es, a, g, m, e: record(env, es, a, g, m, e, gamma, boot))(
                s, x, y, ms, extra
            )
            return (ms.next_state, ms.over), (stored, ms.reward)

        steps = (jax.random.split(k_run, env.max_steps), jnp.arange(env.max_steps))
        _, (traj, task_reward) = jax.lax.scan(body, (s0, over0), steps)
        return traj, task_reward.sum(axis=0), traj.valid.sum(axis=0)

    def __call__(self, state: Any, key: jax.Array) -> tuple[Any, dict]:
        """Collect ``n_envs`` episodes, learn on them, count them."""
        k_collect, k_learn = jax.random.split(key)
        traj, returns, lengths = self.collect(state, k_collect)
        state, metrics = self.learn(state, traj, k_learn)
        state = state.replace(episode=state.episode + self.n_envs)
        metrics = dict(metrics)
        metrics.update(
            train_return=returns.mean(), episode_length=lengths.mean().astype(jnp.float32)
        )
        return state, metrics
