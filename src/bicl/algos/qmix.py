"""QMIX baseline (Rashid et al., 2018) in the full action space move x guard.

The learner is :class:`bicl.learners.qmix.QMIX`, the one Bi-CL uses as its graph upper level;
only the codec differs: :class:`~bicl.learners.codecs.ProductCodec` makes each robot's utility
range over (move option, guard) pairs with the joint feasibility mask. Graph: move = next node;
route: velocity discretised to ``velocity_levels`` evenly spaced values in ``[-v_max, v_max]``.
"""

from __future__ import annotations

from flax import struct

from bicl.algos.baseline import OffPolicyBaseline
from bicl.learners.codecs import ProductCodec
from bicl.learners.qmix import QMIX, QMIXConfig


@struct.dataclass
class QMIXBaselineConfig:
    """QMIX hyper-parameters: the learner's (Bi-CL's defaults, unchanged) and the route
    task's velocity discretisation."""

    qmix: QMIXConfig = QMIXConfig()
    # velocities -v_max .. v_max in this many even steps (7 with v_max = 3: -3, -2, ..., 3);
    # unused on discrete-move tasks
    velocity_levels: int = struct.field(pytree_node=False, default=7)


class QMIXBaseline(OffPolicyBaseline):
    """The QMIX baseline algorithm (``--algo qmix``): per-robot utilities over move x guard +
    monotonic mixer, epsilon-greedy over valid pairs. Named apart from the learner it trains,
    :class:`bicl.learners.qmix.QMIX` (which Bi-CL's graph upper level uses too), as MADDPG and
    MAPPO are apart from ``DDPG`` and ``PPO``."""

    name = "qmix"
    config_cls = QMIXBaselineConfig
    loss_names = ("td_loss",)

    def make_learner(self) -> QMIX:
        codec = ProductCodec(self.env, self.cfg.velocity_levels)
        return QMIX(
            self.env, codec, self.cfg.qmix, self.train.gamma, self.train.bootstrap_truncation
        )

    def parameters(self, state):
        return state.learner.params
