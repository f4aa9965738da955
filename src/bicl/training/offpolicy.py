"""The off-policy collection driver shared by Bi-CL, MADDPG and QMIX.

One iteration runs ``n_envs`` episodes in lock-step (a ``while_loop`` until every one has ended
or the horizon is reached); at every step it stores the transitions in the FIFO replay buffer and
performs ``updates_per_step`` learner updates (Algorithm 1 makes one per transition). Steps of
episodes that already ended are stored with ``valid = False`` (the buffer takes fixed-size
batches) and carry zero weight in every loss; ``ended`` marks the last step of an episode (what
an n-step buffer needs to keep windows inside one episode).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from bicl.envs.protocol import Environment, episode_over, step


class OffPolicyLoop:
    """One iteration of lock-step collection with per-step learning, as ``init``/``cond``/
    ``body``/``finish`` pieces so a benchmark can also drive ``body`` from Python.

    Args:
        state: learner state with fields ``buffer`` (flashbax state) and ``episode``.
        act: ``(state, env_state, key) -> (x, y, extra)`` for one env (vmapped here); ``extra``
            is stored in the transition (e.g. critic features, option indices).
        learn: ``(state, batch, key, phase) -> (state, losses)`` on a sampled batch; ``phase``
            is ``u mod update_period`` of the update's index ``u`` (a Python int), or None
            when updates are not grouped.
        loss_names: keys of ``losses`` (for zero-initialised accumulators).
        updates_per_step: learner updates after each lock-step env step (each on a fresh batch).
        bootstrap_truncation: if False, a time-limit end is stored as terminal.
        update_period: the learner's update cycle (DDPG: ``policy_delay``); when it divides
            ``updates_per_step`` updates are grouped by phase (see ``learn``).
    """

    def __init__(
        self,
        env: Environment,
        n_envs: int,
        gamma: float,
        buffer,
        act: Callable[[Any, Any, jax.Array], tuple[jax.Array, jax.Array, dict]],
        learn: Callable[[Any, dict, jax.Array], tuple[Any, dict]],
        loss_names: tuple[str, ...],
        updates_per_step: int = 1,
        bootstrap_truncation: bool = True,
        update_period: int = 1,
    ):
        self.env, self.n_envs, self.gamma, self.buffer = env, n_envs, gamma, buffer
        self.act, self.learn, self.loss_names = act, learn, loss_names
        self.updates_per_step = updates_per_step
        self.bootstrap_truncation = bootstrap_truncation
        self.update_period = max(int(update_period), 1)

    def _zeros(self) -> dict:
        return {name: jnp.zeros(()) for name in self.loss_names}

    def init(self, state: Any, key: jax.Array) -> tuple:
        env, n_envs = self.env, self.n_envs
        k_reset, k_loop = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
        over0 = jax.vmap(lambda es: episode_over(env, es))(s0)
        return (
            state,
            s0,
            over0,
            jnp.zeros((), jnp.int32),
            jnp.zeros(n_envs),
            jnp.zeros(n_envs, jnp.int32),
            self._zeros(),
            jnp.zeros((), jnp.int32),
            k_loop,
        )

    def cond(self, carry) -> jax.Array:
        _, _, over, t, *_ = carry
        return (t < self.env.max_steps) & ~jnp.all(over)

    def _learn_many(self, st, key):
        buffer, names, n = self.buffer, self.loss_names, self.updates_per_step
        period = self.update_period if n % self.update_period == 0 else 1
        # the storage is read, never written, here: keep it out of the scan carry (and out of
        # any select a vmapped cond makes of this function's result)
        storage = st.buffer
        lean = st.replace(buffer=None)

        def group(carry, keys):
            # `period` updates unrolled, each told its static phase (the learner may skip work
            # that only some phases do, e.g. the delayed actor step)
            st_u, acc = carry
            for phase in range(period):
                k_s, k_l = jax.random.split(keys[phase])
                batch = buffer.sample(storage, k_s).experience
                st_u, ls = self.learn(st_u, batch, k_l, phase if period > 1 else None)
                acc = {name: acc[name] + ls[name] / n for name in names}
            return (st_u, acc), None

        keys = jax.random.split(key, n).reshape(n // period, period, -1)
        (lean, losses), _ = jax.lax.scan(group, (lean, self._zeros()), keys)
        return lean.replace(buffer=storage), losses

    def body(self, carry, active: jax.Array | None = None) -> tuple:
        """One lock-step env step and its updates; with ``active`` (traced) the replay add is
        masked by it (see :meth:`masked_body`)."""
        env, buffer, gamma = self.env, self.buffer, self.gamma
        st, s, over, t, ret, length, loss_sum, n_upd, k = carry
        k, k_act, k_learn = jax.random.split(k, 3)
        acts = jax.random.split(k_act, self.n_envs)
        x, y, extra = jax.vmap(lambda es, kk: self.act(st, es, kk))(s, acts)
        out = jax.vmap(lambda es, a, g: step(env, es, a, g))(s, x, y)
        shaped = out.reward + jax.vmap(lambda a, b: env.shaping(a, b, gamma))(s, out.next_state)
        valid = ~over
        ended = jax.vmap(lambda es: episode_over(env, es))(out.next_state)
        transition = {
            "state": s,
            "x": x,
            "y": y,
            "reward": env.reward_scale * shaped,
            "next_state": out.next_state,
            "terminated": out.terminated
            if self.bootstrap_truncation
            else out.terminated | out.truncated,
            "valid": valid,
            "ended": ended,
            **extra,
        }
        added = buffer.add(st.buffer, transition, active)
        learned = buffer.can_sample(added)

        def learn(lean, k_):  # the storage is an operand, never a result (see _learn_many)
            st_l, ls = self._learn_many(lean.replace(buffer=added), k_)
            return st_l.replace(buffer=None), ls

        lean, losses = jax.lax.cond(
            learned, learn, lambda s_, _: (s_, self._zeros()), st.replace(buffer=None), k_learn
        )
        st = lean.replace(buffer=added)
        loss_sum = {name: loss_sum[name] + losses[name] for name in self.loss_names}
        s = jax.tree.map(
            lambda a, b: jnp.where(valid.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
            out.next_state,
            s,
        )
        ret = ret + jnp.where(valid, out.reward, 0.0)
        length = length + valid
        over = over | ended
        return st, s, over, t + 1, ret, length, loss_sum, n_upd + learned, k

    def finish(self, carry) -> tuple[Any, dict]:
        st, _, _, _, ret, length, loss_sum, n_upd, _ = carry
        st = st.replace(episode=st.episode + self.n_envs)
        metrics = {name: loss_sum[name] / jnp.maximum(n_upd, 1) for name in self.loss_names}
        metrics.update(train_return=ret.mean(), episode_length=length.mean().astype(jnp.float32))
        return st, metrics

    def masked_body(self, carry) -> tuple:
        """:meth:`body` for a run of a runs-vmapped block whose iteration may already be over:
        then everything stays as it was (the replay storage by a masked add, the rest, all
        small, by a select), so the run ends exactly where it would have ended alone."""
        active = self.cond(carry)
        new = self.body(carry, active)
        storage = new[0].buffer
        old = (carry[0].replace(buffer=None), *carry[1:])
        new = (new[0].replace(buffer=None), *new[1:])
        picked = jax.tree.map(lambda a, b: jnp.where(active, a, b), new, old)
        return (picked[0].replace(buffer=storage), *picked[1:])

    def __call__(
        self, state: Any, key: jax.Array, axis_name: str | None = None
    ) -> tuple[Any, dict]:
        """Run one batch of ``n_envs`` episodes with per-step learning (a ``while_loop``).

        ``axis_name``: the name of a vmapped runs axis this call is traced under. The loop
        then runs until every run of the block is done (one predicate for the block, so XLA
        keeps a plain loop instead of selecting over every run's whole state at every step),
        and runs already done step through :meth:`masked_body` unchanged."""
        carry = self.init(state, key)
        if axis_name is None:
            return self.finish(jax.lax.while_loop(self.cond, self.body, carry))

        def cond(c):
            return jax.lax.pmax(self.cond(c).astype(jnp.int32), axis_name) > 0

        return self.finish(jax.lax.while_loop(cond, self.masked_body, carry))
