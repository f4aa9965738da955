"""FIFO experience replay (flashbax) shared by every off-policy learner.

``n_step = 1`` is a buffer of single transitions. ``n_step > 1`` keeps each env's transitions
in time order (a flashbax trajectory buffer) and turns every sampled window of ``n`` steps into
one n-step transition (:func:`nstep_transition`): the discounted reward of the steps that belong
to the sampled step's episode, the state to bootstrap from and its discount ``gamma^m``. Both
kinds have the same ``init / add / can_sample / sample`` interface, so the collection loop does
not know which one it fills.
"""

from __future__ import annotations

import math
from typing import Any

import flashbax as fbx
import jax
import jax.numpy as jnp
from flax import struct

from bicl.rl.transition import Transition


def make_replay(
    capacity: int,
    min_size: int,
    batch_size: int,
    add_batch: bool = True,
    *,
    n_step: int = 1,
    n_envs: int = 1,
    gamma: float = 1.0,
    cut=None,
):
    """A FIFO buffer; ``add`` takes a leading batch axis of envs (``n_envs`` of them).

    Transitions (:class:`bicl.rl.transition.Transition`) are whole pytrees (env states included),
    so a learner can recompute any observation or mask it needs from the stored states instead
    of the buffer knowing about it. With ``n_step > 1`` samples carry a ``discount`` (see
    :func:`nstep_transition`); ``cut`` (a function of a sampled window, see there) stops a
    window at an exploratory step.
    """
    if n_step < 1:
        raise ValueError(f"n_step must be >= 1, got {n_step}")
    if n_step == 1:
        return ItemReplay(capacity, min_size, batch_size, add_batch)
    return NStepReplay(capacity, min_size, batch_size, n_envs, n_step, gamma, cut)


def _keep_index(new, old, active: jax.Array):
    """``new`` flashbax state with the write position of ``old`` unless ``active``: the second
    half of a masked add (the first writes back the rows it would overwrite)."""
    return new.replace(
        current_index=jnp.where(active, new.current_index, old.current_index),
        is_full=jnp.where(active, new.is_full, old.is_full),
    )


class ItemReplay:
    """A FIFO buffer of single transitions (a flashbax item buffer) whose ``add`` can be masked.

    ``add(state, batch, active)`` with a traced ``active = False`` leaves the buffer unchanged by
    writing back the rows it would overwrite and keeping the write index: a runs-vmapped loop
    (``docs/performance.md``) then never selects between two copies of the whole storage.
    """

    def __init__(self, capacity: int, min_size: int, batch_size: int, add_batch: bool = True):
        self.capacity, self.add_batch = capacity, add_batch
        self._buf = fbx.make_item_buffer(
            max_length=capacity,
            min_length=min_size,
            sample_batch_size=batch_size,
            add_batches=add_batch,
        )

    def init(self, template: Any):
        return self._buf.init(template)

    def add(self, state, batch: Transition, active: jax.Array | None = None):
        if active is None:
            return self._buf.add(state, batch)
        n = jax.tree.leaves(batch)[0].shape[0] if self.add_batch else 1
        slots = (state.current_index + jnp.arange(n)) % self.capacity
        # item-buffer storage is [1, capacity, ...]: the rows this add would overwrite
        old = jax.tree.map(
            lambda e: e[0, slots] if self.add_batch else e[0, slots[0]], state.experience
        )
        kept = jax.tree.map(lambda new, o: jnp.where(active, new, o), batch, old)
        return _keep_index(self._buf.add(state, kept), state, active)

    def can_sample(self, state) -> jax.Array:
        return self._buf.can_sample(state)

    def sample(self, state, key: jax.Array):
        return self._buf.sample(state, key)


def replay_for(train, n_step: int = 1, cut=None):
    """The replay buffer of a ``TrainConfig`` (capacity, warm-up, batch, envs, gamma) for a
    learner with ``n_step`` targets (and its window ``cut``, if any): what every off-policy
    algorithm builds."""
    return make_replay(
        train.buffer_size,
        max(train.warmup, 1),
        train.batch_size,
        n_step=n_step,
        n_envs=train.n_envs,
        gamma=train.gamma,
        cut=cut,
    )


@struct.dataclass
class NStepSample:
    experience: Transition


def nstep_transition(seq: Transition, gamma: float, cut: jax.Array | None = None) -> Transition:
    """One n-step transition per window of ``seq`` (leaves ``[B, n, ...]``, time order).

    Step ``k`` of a window counts when it is valid and no earlier step of the window ended its
    episode, so a window never reaches into the next episode. With ``cut`` (bool ``[B, n]``)
    a step ``k >= 1`` marked there ends the window before it, as Watkins's Q(lambda) cuts its
    trace at an exploratory action: the return then bootstraps from the state where the
    exploration began, so it is the greedy policy's, not the behaviour's. With ``m`` counted
    steps the result has the first step's fields, ``reward = sum_k gamma^k r_k`` over counted steps,
    ``next_state`` and ``terminated`` of the last counted step, and ``discount = gamma^m``
    (the TD target is ``reward + discount (1 - terminated) Q(next_state)``).
    """
    valid, ended = seq.valid, seq.ended
    b, n = valid.shape
    before = jnp.concatenate([jnp.ones((b, 1), bool), ~ended[:, :-1]], axis=1)
    if cut is not None:
        before = before & jnp.concatenate([jnp.ones((b, 1), bool), ~cut[:, 1:]], axis=1)
    counted = jnp.cumprod(valid & before, axis=1).astype(bool)
    m = counted.sum(axis=1)
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)
    reward = jnp.sum(jnp.where(counted, powers * seq.reward, 0.0), axis=1)
    last = jnp.maximum(m - 1, 0)

    def at_last(x):
        idx = last.reshape((b,) + (1,) * (x.ndim - 1))
        return jnp.take_along_axis(x, idx, axis=1)[:, 0]

    return jax.tree.map(lambda x: x[:, 0], seq).replace(
        reward=reward.astype(seq.reward.dtype),
        next_state=jax.tree.map(at_last, seq.next_state),
        terminated=at_last(seq.terminated),
        discount=(gamma ** m.astype(jnp.float32)),
    )


class NStepReplay:
    """n-step replay over a flashbax trajectory buffer (one time-ordered row per env)."""

    def __init__(
        self, capacity: int, min_size: int, batch_size: int, n_envs: int, n: int, gamma, cut=None
    ):
        # cut: None, or a function of a sampled window (Transition, leaves [B, n, ...]) giving
        # bool[B, n], the steps that end a window before them (nstep_transition)
        self.gamma, self.cut = gamma, cut
        self._max_time = max(capacity // n_envs, n)
        self._buf = fbx.make_trajectory_buffer(
            add_batch_size=n_envs,
            sample_batch_size=batch_size,
            sample_sequence_length=n,
            period=1,
            min_length_time_axis=max(math.ceil(min_size / n_envs), n),
            max_length_time_axis=self._max_time,  # capacity transitions in all
        )

    def init(self, template: Any):
        return self._buf.init(template)

    def add(self, state, batch: Transition, active: jax.Array | None = None):
        """Append one step of every env; a traced ``active = False`` leaves the buffer as it
        was (see :class:`ItemReplay`)."""
        if active is not None:
            # storage is [n_envs, time, ...]: the time slot this add would overwrite
            slot = state.current_index % self._max_time
            old = jax.tree.map(lambda e: e[:, slot], state.experience)
            batch = jax.tree.map(lambda new, o: jnp.where(active, new, o), batch, old)
        new = self._buf.add(state, jax.tree.map(lambda x: x[:, None], batch))
        return new if active is None else _keep_index(new, state, active)

    def can_sample(self, state) -> jax.Array:
        return self._buf.can_sample(state)

    def sample(self, state, key: jax.Array) -> NStepSample:
        seq = self._buf.sample(state, key).experience
        cut = None if self.cut is None else self.cut(seq)
        return NStepSample(experience=nstep_transition(seq, self.gamma, cut))


def discount(batch: Transition, gamma: float):
    """The bootstrap discount of a sampled batch: ``gamma`` or its n-step ``discount``."""
    return gamma if batch.discount is None else batch.discount
