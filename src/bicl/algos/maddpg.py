"""MADDPG baseline (Lowe et al., 2017) in the full action space velocity x guard (route task).

The learner is :class:`bicl.learners.ddpg.DDPG`, the one Bi-CL uses as its route upper level;
only the codec differs: :class:`~bicl.learners.codecs.GumbelGuardCodec` adds a Gumbel-softmax
guard over the feasible guards, and the centralised critic sees every robot's velocity and guard.
"""

from __future__ import annotations

from flax import struct

from bicl.algos.baseline import OffPolicyBaseline
from bicl.errors import BiclError
from bicl.learners.codecs import GumbelGuardCodec
from bicl.learners.ddpg import DDPG, DDPGConfig
from bicl.tasks.protocol import ContinuousMoves


@struct.dataclass
class MADDPGConfig:
    """MADDPG hyper-parameters: the actor-critic learner's and the Gumbel-softmax guard's.

    The learner keeps Bi-CL's defaults (learning rates, tau, noise, network) except
    ``updates_per_step = 4`` instead of 8: with 8 updates per lock-step env step, 2 of 3 seeds
    on route/N3_M3 diverged after ~1100 episodes (critic estimates of +37 and +23 at the start
    state against true discounted returns of -8 and -4, fed by bootstrapping through
    time-limit ends once robots lingered in zones to guard); with 4, all 3 seeds were stable.
    """

    ddpg: DDPGConfig = DDPGConfig(updates_per_step=4)
    # temperature of the relaxed guard in the actor update (1 = the plain softmax)
    gumbel_temperature: float = struct.field(pytree_node=False, default=1.0)
    # hard one-hot forward pass with the relaxed gradient (as in MADDPG's discrete actions)
    straight_through: bool = struct.field(pytree_node=False, default=True)


class MADDPG(OffPolicyBaseline):
    """Independent actors (velocity + guard) with one centralised critic ``Q(s, x, y)``."""

    name = "maddpg"
    config_cls = MADDPGConfig
    loss_names = ("critic_loss", "actor_loss")

    def make_learner(self) -> DDPG:
        if not isinstance(self.env.move_space, ContinuousMoves):
            raise BiclError("maddpg needs a task with continuous moves (route); use qmix or mappo")
        cfg = self.cfg
        codec = GumbelGuardCodec(
            self.env,
            cfg.gumbel_temperature,
            cfg.straight_through,
            cfg.ddpg.velocity_margin,
            cfg.ddpg.stop_band,
        )
        return DDPG(self.env, codec, cfg.ddpg, self.train.gamma, self.train.bootstrap_truncation)

    def parameters(self, state):
        return {"actor": state.learner.actor, "critic": state.learner.critic}
