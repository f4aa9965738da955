"""What the off-policy baselines (MADDPG, QMIX) share: one of the shared learners over a
full-action codec, a FIFO replay buffer and :class:`~bicl.rl.offpolicy.OffPolicyLoop`.

This is Bi-CL's training loop (:mod:`bicl.algos.bicl`) without its lower and imitation levels:
the learner picks the whole action ``(x, y)`` and is trained on the plain task reward.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
from flax import struct

from bicl.algos.base import Algorithm, HParams
from bicl.rl.offpolicy import LoopConfig, OffPolicyLoop
from bicl.rl.replay import replay_for
from bicl.rl.transition import Transition, template


@struct.dataclass
class OffPolicyState:
    learner: Any
    buffer: Any
    episode: jax.Array


class OffPolicyBaseline(Algorithm):
    """A learner with ``init / explore / greedy / update`` acting in the full action space.

    Subclasses build the learner (:meth:`make_learner`) and name its losses; its ``explore``
    extra is stored as the transitions' ``extra``, what its ``update`` reads back.
    """

    uses_optimiser = False
    loss_names: ClassVar[tuple[str, ...]]

    def __init__(self, env, train, cfg=None):
        super().__init__(env, train, cfg)
        self.learner = self.make_learner()
        self.buffer = replay_for(train, self.learner.cfg.n_step, self.learner.window_cut())
        config = LoopConfig.of(train, self.learner)
        self.loop = OffPolicyLoop(env, config, self.buffer, self._act, self._learn, self.loss_names)

    @abc.abstractmethod
    def make_learner(self) -> Any:
        """The shared learner over this baseline's full-action codec."""

    def _act(self, st: OffPolicyState, env_state, key):
        (x, y), extra = self.learner.explore(st.learner, env_state, key, st.episode)
        return x, y, extra

    def _learn(self, st: OffPolicyState, batch: Transition, key, phase=None):
        learner, losses = self.learner.update(st.learner, batch, key, phase, st.episode)
        return st.replace(learner=learner), losses

    def _template(self, learner_state) -> Transition:
        """A zero transition with the shapes and dtypes the loop stores (initialises the
        buffer); derived from one ``explore`` call so it follows the codec."""
        env = self.env
        s = env.reset(jax.random.PRNGKey(0))
        st = OffPolicyState(learner=learner_state, buffer=None, episode=jnp.zeros((), jnp.int32))
        x, y, extra = self._act(st, s, jax.random.PRNGKey(0))
        return template(env, x, y, extra)

    def init(self, key: jax.Array, hp: HParams) -> OffPolicyState:
        learner = self.learner.init(key)
        return OffPolicyState(
            learner=learner,
            buffer=self.buffer.init(self._template(learner)),
            episode=jnp.zeros((), jnp.int32),
        )

    def iteration(self, state: OffPolicyState, hp: HParams, key: jax.Array, axis_name=None):
        return self.loop(state, key, axis_name)

    def exploration_policy(self, state: OffPolicyState):
        """The policy that collects training data at ``state`` (exploration included)."""

        def act(env_state, key):
            x, y, _ = self._act(state, env_state, key)
            return x, y

        return act

    def decentralised_policy(self, state: OffPolicyState):
        def act(env_state, key):
            return self.learner.greedy(state.learner, env_state, state.episode)

        return act
