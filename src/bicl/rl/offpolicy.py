"""The off-policy collection driver shared by Bi-CL, MADDPG and QMIX.

One iteration runs ``n_envs`` episodes in lock-step (a ``while_loop`` until every one has ended
or the horizon is reached); at every step it stores the transitions in the FIFO replay buffer and
performs ``updates_per_step`` learner updates (Algorithm 1 makes one per transition). Steps of
episodes that already ended are stored with ``valid = False`` (the buffer takes fixed-size
batches) and carry zero weight in every loss; ``ended`` marks the last step of an episode (what
an n-step buffer needs to keep windows inside one episode). ``docs/training.md`` describes the
schedule settings.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bicl.errors import InvalidParamError
from bicl.rl.transition import Transition, masked_step, record
from bicl.tasks.protocol import Environment, episode_over


@struct.dataclass
class LoopConfig:
    """How an off-policy iteration collects and learns (all static).

    ``n_envs`` episodes run in lock-step per iteration; ``updates_per_step`` learner updates
    follow every lock-step env step (each on a fresh batch), i.e. ``updates_per_step / n_envs``
    updates per transition; ``bootstrap_truncation = False`` stores a time-limit end as
    terminal; ``update_period`` is the learner's update cycle (TD3: ``policy_delay``): when it
    divides ``updates_per_step`` the updates are grouped by phase (see :class:`OffPolicyLoop`).
    """

    n_envs: int = struct.field(pytree_node=False)
    gamma: float = struct.field(pytree_node=False)
    updates_per_step: int = struct.field(pytree_node=False, default=1)
    bootstrap_truncation: bool = struct.field(pytree_node=False, default=True)
    update_period: int = struct.field(pytree_node=False, default=1)
    # from the learner's episode ``late_from_episode`` on, ``late_updates_per_step`` updates
    # per lock-step step instead of ``updates_per_step`` (0 = no change; :meth:`of` refuses fewer)
    late_updates_per_step: int = struct.field(pytree_node=False, default=0)
    late_from_episode: int = struct.field(pytree_node=False, default=0)

    @classmethod
    def of(cls, train, learner) -> LoopConfig:
        """The loop of a ``TrainConfig`` for a learner with ``cfg.updates_per_step`` (used when
        the TrainConfig says 0) and ``update_period``; a late rate below the run's own rate
        is refused (the schedule only ever adds updates)."""
        n = train.updates_per_step or learner.cfg.updates_per_step
        late = getattr(learner.cfg, "late_updates_per_step", 0)
        if 0 < late < n:
            raise InvalidParamError(
                f"ddpg.late_updates_per_step ({late}) must be 0 (off) or at least the run's "
                f"updates per step ({n})"
            )
        return cls(
            n_envs=train.n_envs,
            gamma=train.gamma,
            updates_per_step=n,
            bootstrap_truncation=train.bootstrap_truncation,
            update_period=max(int(learner.update_period), 1),
            # learners without a late schedule (QMIX) keep one rate throughout
            late_updates_per_step=late,
            late_from_episode=getattr(learner.cfg, "late_from_episode", 0),
        )

    @property
    def late_extra(self) -> int:
        """Updates added per lock-step step from ``late_from_episode`` on (0 = none)."""
        return max(self.late_updates_per_step - self.updates_per_step, 0)


@struct.dataclass
class LoopCarry:
    """The state of one iteration between lock-step env steps."""

    learner: Any  # the algorithm's state; its ``buffer`` field holds the replay storage
    env_state: Any  # [n_envs] env states (frozen once their episode is over)
    over: jax.Array  # bool[n_envs]
    t: jax.Array  # lock-step steps taken
    ret: jax.Array  # float[n_envs]: unshaped task return so far
    length: jax.Array  # int32[n_envs]: steps of each episode so far
    loss_sum: dict  # loss name -> sum over steps that learned
    n_updates: jax.Array  # steps that learned
    key: jax.Array
    # [n_envs] keys, one per episode, for an ``episodic`` act (None otherwise)
    episode_key: jax.Array | None = None


class OffPolicyLoop:
    """One iteration of lock-step collection with per-step learning, as ``init``/``cond``/
    ``body``/``finish`` pieces so a benchmark can also drive ``body`` from Python.

    Args:
        config: the schedule (:class:`LoopConfig`).
        buffer: a replay buffer (:mod:`bicl.rl.replay`); the learner state's ``buffer`` field
            holds its storage, and the state has an ``episode`` field.
        act: ``(state, env_state, key) -> (x, y, extra)`` for one env (vmapped here); ``extra``
            is stored as the transition's ``extra`` (e.g. critic features, option indices).
        learn: ``(state, batch, key, phase) -> (state, losses)`` on a sampled
            :class:`~bicl.rl.transition.Transition` batch; ``phase`` is ``u mod update_period``
            of the update's index ``u`` (a Python int), or None when updates are not grouped.
        loss_names: keys of ``losses`` (for zero-initialised accumulators).
        episodic: ``act`` takes a fourth argument, ``(episode key, step)``: one key per
            episode, fixed through it, and the step's index in the episode (for exploration
            that spans several steps, e.g. :func:`bicl.learners.ddpg.hold_plan`).
        after: ``(state, timed_out) -> state`` at the end of an iteration, ``timed_out``
            (bool []) saying whether every episode of it ran to the time limit (e.g.
            :meth:`bicl.learners.ddpg.DDPG.after_iteration`); None = nothing.
    """

    def __init__(
        self,
        env: Environment,
        config: LoopConfig,
        buffer,
        act: Callable[[Any, Any, jax.Array], tuple[jax.Array, jax.Array, Any]],
        learn: Callable[[Any, Transition, jax.Array, int | None], tuple[Any, dict]],
        loss_names: tuple[str, ...],
        episodic: bool = False,
        after: Callable[[Any, jax.Array], Any] | None = None,
    ):
        self.env, self.config, self.buffer = env, config, buffer
        self.act, self.learn, self.loss_names = act, learn, loss_names
        self.episodic, self.after = episodic, after

    def _zeros(self) -> dict:
        return {name: jnp.zeros(()) for name in self.loss_names}

    def init(self, state: Any, key: jax.Array) -> LoopCarry:
        env, n_envs = self.env, self.config.n_envs
        k_reset, k_loop = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k_reset, n_envs))
        return LoopCarry(
            learner=state,
            env_state=s0,
            over=jax.vmap(lambda es: episode_over(env, es))(s0),
            t=jnp.zeros((), jnp.int32),
            ret=jnp.zeros(n_envs),
            length=jnp.zeros(n_envs, jnp.int32),
            loss_sum=self._zeros(),
            n_updates=jnp.zeros((), jnp.int32),
            key=k_loop,
            # its own stream, so that the default (non-episodic) keys stay as they were
            episode_key=(
                jax.random.split(jax.random.fold_in(key, 1), n_envs) if self.episodic else None
            ),
        )

    def cond(self, carry: LoopCarry) -> jax.Array:
        return (carry.t < self.env.max_steps) & ~jnp.all(carry.over)

    def _learn_many(self, st, key, n: int | None = None):
        buffer, names = self.buffer, self.loss_names
        n = self.config.updates_per_step if n is None else n
        period = self.config.update_period
        period = period if n % period == 0 else 1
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

    def body(
        self, carry: LoopCarry, active: jax.Array | None = None, axis_name: str | None = None
    ) -> LoopCarry:
        """One lock-step env step and its updates; with ``active`` (traced) the replay add is
        masked by it (see :meth:`masked_body`); ``axis_name``: the vmapped runs axis, if any
        (see :meth:`_late`)."""
        env, buffer, cfg = self.env, self.buffer, self.config
        st, s = carry.learner, carry.env_state
        k, k_act, k_learn = jax.random.split(carry.key, 3)
        acts = jax.random.split(k_act, cfg.n_envs)
        if self.episodic:
            x, y, extra = jax.vmap(lambda es, kk, ek: self.act(st, es, kk, (ek, carry.t)))(
                s, acts, carry.episode_key
            )
        else:
            x, y, extra = jax.vmap(lambda es, kk: self.act(st, es, kk))(s, acts)
        ms = jax.vmap(lambda es, o, a, g: masked_step(env, es, o, a, g))(s, carry.over, x, y)
        transition = jax.vmap(
            lambda es, a, g, m, e: record(env, es, a, g, m, e, cfg.gamma, cfg.bootstrap_truncation)
        )(s, x, y, ms, extra)
        added = buffer.add(st.buffer, transition, active)
        learned = buffer.can_sample(added)

        def learn(lean, k_):  # the storage is an operand, never a result (see _learn_many)
            st_l, ls = self._learn_many(lean.replace(buffer=added), k_)
            return st_l.replace(buffer=None), ls

        lean, losses = jax.lax.cond(
            learned, learn, lambda s_, _: (s_, self._zeros()), st.replace(buffer=None), k_learn
        )
        if cfg.late_extra:  # its own key, so the step's own updates are as without it
            k_late = jax.random.fold_in(k_learn, 1)
            lean, losses = self._late(lean, losses, added, learned, k_late, axis_name)
        return LoopCarry(
            learner=lean.replace(buffer=added),
            env_state=ms.next_state,
            over=ms.over,
            t=carry.t + 1,
            ret=carry.ret + ms.reward,
            length=carry.length + ms.live,
            loss_sum={name: carry.loss_sum[name] + losses[name] for name in self.loss_names},
            n_updates=carry.n_updates + learned,
            key=k,
            episode_key=carry.episode_key,
        )

    def _late(self, lean, losses, storage, learned, key, axis_name):
        """The late schedule's extra updates, after the step's own: from ``late_from_episode``
        on (the learner's episode count), ``late_extra`` more, and the step's losses become the
        mean over all of them. Under a vmapped runs axis the branch is taken when any run of
        the block is late (one predicate, so only one branch is computed) and each run keeps
        the extra updates only if it is late itself, as it would alone."""
        cfg, names = self.config, self.loss_names
        late = learned & (lean.episode >= cfg.late_from_episode)
        any_late = late
        if axis_name is not None:
            any_late = jax.lax.pmax(late.astype(jnp.int32), axis_name) > 0

        def more(lean_, k_):
            st_l, ls = self._learn_many(lean_.replace(buffer=storage), k_, cfg.late_extra)
            n, m = cfg.updates_per_step, cfg.late_extra
            return st_l.replace(buffer=None), {
                k: (n * losses[k] + m * ls[k]) / (n + m) for k in names
            }

        out = jax.lax.cond(any_late, more, lambda s_, _: (s_, losses), lean, key)
        if axis_name is None:  # any_late is late
            return out
        return jax.tree.map(lambda a, b: jnp.where(late, a, b), out, (lean, losses))

    def finish(self, carry: LoopCarry) -> tuple[Any, dict]:
        st = carry.learner
        st = st.replace(episode=st.episode + self.config.n_envs)
        if self.after is not None:
            st = self.after(st, jnp.all(carry.length >= self.env.max_steps))
        n_upd = jnp.maximum(carry.n_updates, 1)
        metrics = {name: carry.loss_sum[name] / n_upd for name in self.loss_names}
        metrics.update(
            train_return=carry.ret.mean(), episode_length=carry.length.mean().astype(jnp.float32)
        )
        return st, metrics

    def masked_body(self, carry: LoopCarry, axis_name: str | None = None) -> LoopCarry:
        """:meth:`body` for a run of a runs-vmapped block whose iteration may already be over:
        then everything stays as it was (the replay storage by a masked add, the rest, all
        small, by a select), so the run ends exactly where it would have ended alone."""
        active = self.cond(carry)
        new = self.body(carry, active, axis_name)
        storage = new.learner.buffer

        def lean(c: LoopCarry) -> LoopCarry:
            return c.replace(learner=c.learner.replace(buffer=None))

        picked = jax.tree.map(lambda a, b: jnp.where(active, a, b), lean(new), lean(carry))
        return picked.replace(learner=picked.learner.replace(buffer=storage))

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

        return self.finish(
            jax.lax.while_loop(cond, lambda c: self.masked_body(c, axis_name), carry)
        )
