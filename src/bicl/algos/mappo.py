"""MAPPO baseline (Yu et al., 2022) in the full action space move x guard.

The learner is :class:`bicl.learners.ppo.PPO` driven by
:class:`~bicl.rl.onpolicy.OnPolicyLoop`; the policy head is a codec: on continuous-move
tasks (route) a Gaussian velocity followed by a categorical guard masked at that velocity
(:class:`~bicl.learners.codecs.GaussianGuardPolicy`); on discrete-move tasks (graph) a masked
categorical over the same move x guard options the QMIX baseline uses
(:class:`~bicl.learners.codecs.CategoricalPolicy` over :class:`~bicl.learners.codecs.
ProductCodec`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bicl.algos.base import Algorithm, HParams, TrainConfig
from bicl.learners.codecs import CategoricalPolicy, GaussianGuardPolicy, ProductCodec
from bicl.learners.ppo import PPO, PPOConfig
from bicl.rl.onpolicy import OnPolicyLoop
from bicl.tasks.protocol import ContinuousMoves, Environment


@struct.dataclass
class MAPPOConfig:
    """MAPPO hyper-parameters (the PPO learner's)."""

    ppo: PPOConfig = PPOConfig()


@struct.dataclass
class MAPPOState:
    ppo: Any
    episode: jax.Array


class MAPPO(Algorithm):
    """Independent stochastic actors with a centralised value function ``V(s)``."""

    name = "mappo"
    config_cls = MAPPOConfig
    uses_optimiser = False

    def __init__(self, env: Environment, train: TrainConfig, cfg: MAPPOConfig | None = None):
        super().__init__(env, train, cfg)
        if isinstance(env.move_space, ContinuousMoves):
            codec = GaussianGuardPolicy(env)
        else:
            codec = CategoricalPolicy(ProductCodec(env))
        self.ppo = PPO(env, codec, self.cfg.ppo, train.gamma, train.bootstrap_truncation)
        self.loop = OnPolicyLoop(
            env,
            train.n_envs,
            train.gamma,
            self._act,
            self._learn,
            train.bootstrap_truncation,
            noise_period=self.cfg.ppo.noise_period,
        )

    def _act(self, st: MAPPOState, env_state, key, noise_key=None):
        (x, y), extra = self.ppo.sample(st.ppo, env_state, key, noise_key)
        return x, y, extra

    def _learn(self, st: MAPPOState, traj: dict, key):
        ppo, metrics = self.ppo.update(st.ppo, traj, key)
        return st.replace(ppo=ppo), metrics

    def init(self, key: jax.Array, hp: HParams) -> MAPPOState:
        return MAPPOState(ppo=self.ppo.init(key), episode=jnp.zeros((), jnp.int32))

    def iteration(self, state: MAPPOState, hp: HParams, key: jax.Array, axis_name=None):
        del axis_name  # a fixed-length scan: nothing to keep in step across runs
        return self.loop(state, key)

    def exploration_policy(self, state: MAPPOState):
        """The stochastic policy that collects training data."""

        def act(env_state, key):
            x, y, _ = self._act(state, env_state, key)
            return x, y

        return act

    def decentralised_policy(self, state: MAPPOState):
        """Each robot takes its policy's mode given its own observation."""

        def act(env_state, key):
            return self.ppo.greedy(state.ppo, env_state)

        return act

    def parameters(self, state: MAPPOState) -> Any:
        return {"actor": state.ppo.actor, "critic": state.ppo.critic}
