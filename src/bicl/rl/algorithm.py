"""The algorithm interface every learner (Bi-CL and the baselines) implements.

The registry of the algorithms themselves is :mod:`bicl.algos.base`.

An algorithm turns a protocol environment into three pure functions over a pytree state:
``init(key, hp)``, ``iteration(state, hp, key)`` (collect ``n_envs`` episodes and learn), and
the policies used for evaluation. The trainer vmaps them over seeds and hyper-parameter grids.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import jax
from flax import struct

from bicl.rl.evaluation import Policy
from bicl.tasks.protocol import Environment


@struct.dataclass
class HParams:
    """Per-run hyper-parameters that may differ inside one vmapped sweep."""

    c: float = 0.0  # alignment penalty scale c (0 = no penalty)
    penalty_rate: float = 2e-3  # beta_c of the schedule (not the route discount beta)
    h: float = 3000.0  # schedule midpoint (episodes)


@struct.dataclass
class TrainConfig:
    """Settings shared by every algorithm (static: they fix shapes and loop lengths)."""

    episodes: int = struct.field(pytree_node=False, default=6000)
    n_envs: int = struct.field(pytree_node=False, default=8)  # episodes collected per iteration
    eval_every: int = struct.field(pytree_node=False, default=200)  # episodes between evals
    eval_episodes: int = struct.field(pytree_node=False, default=30)
    gamma: float = struct.field(pytree_node=False, default=0.995)
    batch_size: int = struct.field(pytree_node=False, default=128)
    buffer_size: int = struct.field(pytree_node=False, default=20_000)
    warmup: int = struct.field(pytree_node=False, default=1_000)  # transitions before updates
    # learner updates per lock-step env step; 0 = the upper-level learner's own default (actor-
    # critic: 8 = one per transition as in Algorithm 1; QMIX: 2, more made its TD error diverge)
    updates_per_step: int = struct.field(pytree_node=False, default=0)
    # bootstrap through time-limit ends (partial-episode bootstrapping, Pardo et al. 2018): the
    # critic then treats "never arriving" as unboundedly costly, which on the route task keeps
    # seeds from settling on waiting at the start; False treats the horizon as terminal
    bootstrap_truncation: bool = struct.field(pytree_node=False, default=True)
    # runs of a sweep vmapped together on each device (the runs are first split over every
    # local device; on CPU one device per core): -1 = all of a device's runs; k > 0 = blocks of
    # k, one block after another in the same program (lax.map); 0 = auto: 1 on CPU, where a
    # vmapped block costs more per run than the runs one after another, and all elsewhere
    # (docs/performance.md)
    run_batch: int = struct.field(pytree_node=False, default=0)


class Algorithm(abc.ABC):
    """One learning algorithm over the environment protocol."""

    name: ClassVar[str]
    #: the typed config class of this algorithm's own hyper-parameters
    config_cls: ClassVar[type]
    #: whether the algorithm's training uses the lower-level optimiser (Bi-CL) or not
    uses_optimiser: ClassVar[bool] = False

    def __init__(self, env: Environment, train: TrainConfig, cfg: Any = None):
        self.env, self.train = env, train
        self.cfg = cfg if cfg is not None else self.config_cls()

    def on(self, env: Environment) -> Algorithm:
        """This algorithm over ``env``, an environment with this one's static description and
        array shapes (another instance of the same task, e.g. one graph of a padded group:
        ``docs/training.md``). Used inside a traced program, where ``env``'s parameters are
        data."""
        return type(self)(env, self.train, self.cfg)

    @abc.abstractmethod
    def init(self, key: jax.Array, hp: HParams) -> Any:
        """Initial learner state; must have an int ``episode`` field (episodes so far)."""

    @abc.abstractmethod
    def iteration(
        self, state: Any, hp: HParams, key: jax.Array, axis_name: str | None = None
    ) -> tuple[Any, dict]:
        """Collect ``train.n_envs`` episodes, learn, return the new state and scalar metrics.

        ``axis_name`` names the vmapped runs axis when the trainer batches runs (a loop with a
        data-dependent length uses it to keep one trip count per block)."""

    @abc.abstractmethod
    def decentralised_policy(self, state: Any) -> Policy:
        """Each robot acts on its own observation only (T-Reward)."""

    def training_policy(self, state: Any, hp: HParams) -> Policy:
        """The policy training sees (RL-Reward); baselines: the decentralised one."""
        return self.decentralised_policy(state)

    @abc.abstractmethod
    def parameters(self, state: Any) -> Any:
        """The learned network parameters (hashed into ``params_sha256``)."""
