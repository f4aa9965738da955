"""Bi-CL (paper Algorithm 1).

Per step: an exploratory move ``x^i`` from the upper level ``pi_hat^i``, the imitation policies'
probabilities ``p_eta^i``, the lower level ``y* = argmax_y U(s, x, y) - c_k sum_i H_i`` solved
exactly by :func:`bicl.solve_guards`, the reward ``U(s, x, y*)`` (+ goal bonus, + shaping for the
training signal), a FIFO replay buffer, and one update of the upper level and of ``eta``.

The upper level is chosen by the protocol's move space: continuous moves -> independent
deterministic actors with one centralised critic ``Q(s, x)`` (MADDPG over ``x`` only); discrete
moves -> QMIX over ``x`` only. Both are the same learners the baselines use, with the move-only
codecs.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from bicl.algos.base import Algorithm, HParams, TrainConfig
from bicl.learners.ddpg import DDPG, DDPGConfig, VelocityCodec
from bicl.learners.imitation import Imitation, ImitationConfig
from bicl.learners.qmix import QMIX, MoveCodec, QMIXConfig
from bicl.rl.offpolicy import LoopConfig, OffPolicyLoop
from bicl.rl.replay import replay_for
from bicl.rl.transition import Transition, template
from bicl.solvers.alignment import penalty_schedule
from bicl.solvers.lower_level import solve_guards
from bicl.tasks.protocol import ContinuousMoves, Environment


@struct.dataclass
class BiCLConfig:
    """Bi-CL hyper-parameters: the upper level's (by move space), and the imitation level's.

    The route upper level makes 16 updates per lock-step env step, two per transition rather
    than Algorithm 1's one: at the paper's 6000 episodes that closed a third of the gap to
    the exact optimum on N3_M3 and N4_M4, and no other setting measured did
    (``docs/quality.md``); it doubles the training time. Its actor and critics are 128 x 128
    (the baselines' 64 x 64): on N3_M3, N4_M4 and N5_M4 the width gained 0.1 to 0.4 on top of
    the route's zone features, at about twice the wall time. Its
    actor is updated on every critic update (``ddpg.policy_delay = 1``, TD3's 2 elsewhere),
    and its greedy policy runs a slow Polyak average of the actor (``ddpg.eval_actor =
    "average"``, rate ``ddpg.average_tau = 1e-3 / 3``) kept for the greedy policy alone:
    together they took N5_M4 from 11.1% to 10.0% of the exact optimum and left N3_M3 and
    N4_M4 level, at about 1.4 times the wall time. A team that stays at the start for a
    whole iteration (every episode at the time limit) is tried moving together in the next
    (``ddpg.hold_when_stuck`` with the team hold, ``hold_prob = 0.2``, ``hold_steps = 10``),
    which kept every seed crossing on a machine whose rounding left one standing before; and
    from episode 1000 every lock-step step makes 40 updates (``ddpg.late_updates_per_step``,
    ``ddpg.late_from_episode``), which brings the late climb forward. The exploration noise
    reaches its floor at episode 1500 (``ddpg.noise_decay_episodes``), unit velocities within
    0.2 of 0 execute as an exact stop, the best speed to guard at, with the band opening
    linearly until episode 1500 (``ddpg.stop_band``, ``ddpg.stop_band_episodes``), and the
    top speed is reached before ``tanh`` saturates (``ddpg.velocity_margin = 0.1``):
    together they made N5_M4 the last route preset to converge by the paper's criterion
    within its 6000 episodes (at 3600, with a gap of 7.7% to the exact optimum, against
    9.5% and no convergence before; ``docs/quality.md``). The graph upper level's n-step
    windows end at exploratory steps (``qmix.cut_at_exploration``), which at the paper's
    10000 episodes brought the graphs measured much closer to their optima, and it is
    Weighted QMIX with central weights (``qmix.weighting = "central"``, ``qmix.weight_alpha
    = 0.05``): on the 15 frozen ``dense_3_10`` graphs that took the gap of the means from
    7.7% to 2.1%, with every graph at or above its naive team (``docs/quality.md``). Its
    learning rate falls linearly to a tenth by episode 10000 (``qmix.lr_end = 0.1``): in a
    rerun of all 15 graphs on another machine the constant rate left one seed of graph 4
    below its naive team at the last evaluation; with the falling rate three draws of the
    45 seeds ended every seed at or above it (gaps 1.7%, 3.0% and 2.6%), though late dips
    remain.
    """

    ddpg: DDPGConfig = DDPGConfig(
        updates_per_step=16,
        hidden=(128, 128),
        policy_delay=1,
        eval_actor="average",
        average_tau=1e-3 / 3,
        hold_prob=0.2,
        hold_team=True,
        hold_steps=10,
        hold_when_stuck=True,
        late_updates_per_step=40,
        late_from_episode=1000,
        noise_decay_episodes=1500,
        stop_band=0.2,
        stop_band_episodes=1500,
        velocity_margin=0.1,
    )
    qmix: QMIXConfig = QMIXConfig(
        cut_at_exploration=True, weighting="central", weight_alpha=0.05, lr_end=0.1
    )
    imitation: ImitationConfig = ImitationConfig()
    # the upper level's learner: "auto" = by move space (continuous -> actor-critic, discrete
    # -> QMIX); "qmix" on a continuous-move task learns over velocity_levels evenly spaced
    # velocities (the route: 7 = the integer speeds -3..3)
    upper: str = struct.field(pytree_node=False, default="auto")
    velocity_levels: int = struct.field(pytree_node=False, default=7)


@struct.dataclass
class BiCLState:
    upper: Any
    eta: Any
    buffer: Any
    episode: jax.Array


class BiCL(Algorithm):
    """Bi-level Coordination Learning over any protocol environment."""

    name = "bicl"
    config_cls = BiCLConfig
    uses_optimiser = True

    def __init__(self, env: Environment, train: TrainConfig, cfg: BiCLConfig | None = None):
        super().__init__(env, train, cfg)
        continuous = isinstance(env.move_space, ContinuousMoves)
        kind = self.cfg.upper
        if kind not in ("auto", "actor_critic", "qmix"):
            raise ValueError(f"upper must be auto, actor_critic or qmix, got {kind!r}")
        if kind == "actor_critic" and not continuous:
            raise ValueError("upper=actor_critic needs continuous moves; this task's are discrete")
        if continuous and kind != "qmix":
            self.upper = DDPG(
                env,
                VelocityCodec(env, self.cfg.ddpg.velocity_margin, self.cfg.ddpg.stop_band),
                self.cfg.ddpg,
                train.gamma,
                train.bootstrap_truncation,
            )
            self.upper_losses = ("critic_loss", "actor_loss")
        else:
            codec = MoveCodec(env, self.cfg.velocity_levels)
            self.upper = QMIX(env, codec, self.cfg.qmix, train.gamma, train.bootstrap_truncation)
            self.upper_losses = ("td_loss", "central_loss") if self.upper.weighted else ("td_loss",)
        self.eta = Imitation(env, self.cfg.imitation)
        self.buffer = replay_for(train, self.upper.cfg.n_step, self.upper.window_cut())
        LoopConfig.of(train, self.upper)  # the schedule's checks, before anything is built

    # -- state ----------------------------------------------------------------------------
    def _template(self, upper) -> Transition:
        """A zero transition shaped like what the loop stores (from one ``explore`` call)."""
        env = self.env
        s = env.reset(jax.random.PRNGKey(0))
        k, zero = jax.random.PRNGKey(0), jnp.zeros((), jnp.int32)
        if getattr(self.upper, "episodic", False):
            (x, _), extra = self.upper.explore(upper, s, k, zero, (k, zero))
        else:
            (x, _), extra = self.upper.explore(upper, s, k, zero)
        return template(env, x, jnp.zeros((env.n_robots,), jnp.int32), extra)

    def init(self, key: jax.Array, hp: HParams) -> BiCLState:
        ku, ke = jax.random.split(key)
        upper = self.upper.init(ku)
        return BiCLState(
            upper=upper,
            eta=self.eta.init(ke),
            buffer=self.buffer.init(self._template(upper)),
            episode=jnp.zeros((), jnp.int32),
        )

    def parameters(self, state: BiCLState) -> Any:
        up = state.upper
        if isinstance(self.upper, DDPG):
            upper = {"actor": up.actor, "critic": up.critic}
        else:
            upper = up.params
        return {"upper": upper, "eta": state.eta.params}

    # -- acting -----------------------------------------------------------------------------
    def c_k(self, state: BiCLState, hp: HParams) -> jax.Array:
        """The penalty coefficient of the current training episode."""
        return penalty_schedule(state.episode, hp.c, hp.penalty_rate, hp.h)

    def _lower_level(self, state: BiCLState, hp: HParams, env_state, x):
        probs = self.eta.probs(state.eta.params, env_state, x)
        # exact while K^n is small, coordinate ascent beyond (10+ robots)
        return solve_guards(self.env, env_state, x, probs, self.c_k(state, hp), method="auto")

    def _loop(self, hp: HParams) -> OffPolicyLoop:
        episodic = getattr(self.upper, "episodic", False)

        def act(st, env_state, k, context=None):
            if episodic:
                (x, _), extra = self.upper.explore(st.upper, env_state, k, st.episode, context)
            else:
                (x, _), extra = self.upper.explore(st.upper, env_state, k, st.episode)
            y = self._lower_level(st, hp, env_state, x)
            return x, y, extra

        def learn(st, batch, k, phase):
            upper, losses = self.upper.update(st.upper, batch, k, phase, st.episode)
            eta, eta_loss = self.eta.update(st.eta, batch.state, batch.x, batch.y, batch.valid)
            return st.replace(upper=upper, eta=eta), {**losses, "imitation_loss": eta_loss}

        names = self.upper_losses + ("imitation_loss",)
        config = LoopConfig.of(self.train, self.upper)
        after = None
        if hasattr(self.upper, "after_iteration"):  # the actor-critic's stuck flag

            def after(st, timed_out):
                return st.replace(upper=self.upper.after_iteration(st.upper, timed_out))

        return OffPolicyLoop(self.env, config, self.buffer, act, learn, names, episodic, after)

    def iteration(self, state: BiCLState, hp: HParams, key: jax.Array, axis_name=None):
        new, metrics = self._loop(hp)(state, key, axis_name)
        metrics["c_k"] = self.c_k(state, hp)
        return new, metrics

    def decentralised_policy(self, state: BiCLState):
        def act(env_state, key):
            x, _ = self.upper.greedy(state.upper, env_state, state.episode)
            return x, self.eta.greedy(state.eta.params, env_state, x)

        return act

    def training_policy(self, state: BiCLState, hp: HParams):
        def act(env_state, key):
            x, _ = self.upper.greedy(state.upper, env_state, state.episode)
            return x, self._lower_level(state, hp, env_state, x)

        return act
