"""QMIX machinery: per-robot utilities ``Q^i(o^i, a)`` over a masked discrete action set and a
monotonic mixer over the global state, with target networks and epsilon-greedy exploration.

The action set comes from a codec, so the same learner is Bi-CL's graph upper level (actions =
moves only, :class:`MoveCodec`) and the QMIX baseline (actions = move x guard:
:class:`bicl.learners.codecs.ProductCodec`). This module is the learner only; the QMIX
*baseline* algorithm that trains it on the full action space is
:class:`bicl.algos.qmix.QMIXBaseline` (registered as ``qmix``).
"""

from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from bicl.rl.features import critic_state, on_off_auto
from bicl.rl.networks import (
    MLP,
    PerRobot,
    QMixer,
    lr_factor,
    masked_logits,
    scale_updates,
    soft_update,
)
from bicl.rl.replay import discount
from bicl.rl.transition import Transition
from bicl.tasks.protocol import ContinuousMoves, DiscreteMoves, Environment


class QMIXCodec(Protocol):
    """A discrete per-robot action set with a state-dependent mask."""

    n_options: int

    def mask(self, env: Environment, state: Any) -> jax.Array:
        """bool[n, n_options]: valid actions."""

    def decode(self, env: Environment, state: Any, a: jax.Array):
        """Env action ``(x, y or None)`` of option indices ``a`` int[n]."""


def velocity_levels(space: ContinuousMoves, levels: int) -> jax.Array:
    """float32[levels]: velocities evenly spaced over ``[low, high]`` (with ``v_max = 3`` and 7
    levels, the integer speeds -3..3 that the exact optimum of :mod:`bicl.analysis.optimum`
    uses)."""
    if levels < 2:
        raise ValueError(f"velocity levels must be >= 2, got {levels}")
    # float64 grid, then float32: jnp.linspace in float32 misses e.g. -1 by one ulp
    return jnp.asarray(np.linspace(float(space.low), float(space.high), levels), jnp.float32)


class MoveCodec:
    """Actions = the task's moves only: its discrete moves (masked by ``move_mask``), or for a
    continuous-move task ``levels`` velocities of :func:`velocity_levels`, all valid."""

    def __init__(self, env: Environment, levels: int = 7):
        self.continuous = isinstance(env.move_space, ContinuousMoves)
        if self.continuous:
            self.moves = velocity_levels(env.move_space, levels)
            self.n_options = int(self.moves.shape[0])
        elif isinstance(env.move_space, DiscreteMoves):
            self.n_options = env.move_space.n
        else:
            raise TypeError(f"MoveCodec cannot encode {env.move_space!r}")

    def mask(self, env, state):
        if self.continuous:
            return jnp.ones((env.n_robots, self.n_options), bool)
        return env.move_mask(state)

    def decode(self, env, state, a):
        return (self.moves[a] if self.continuous else a), None


@struct.dataclass
class QMIXConfig:
    """Hyper-parameters of the QMIX learner (defaults shared by Bi-CL and the QMIX baseline)."""

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(64, 64))
    lr: float = struct.field(pytree_node=False, default=5e-4)
    # the learning rate falls linearly to lr_end x lr at episode lr_decay_episodes
    # (networks.lr_factor); lr_end = 1 = constant
    lr_end: float = struct.field(pytree_node=False, default=1.0)
    lr_decay_episodes: int = struct.field(pytree_node=False, default=10000)
    tau: float = struct.field(pytree_node=False, default=0.005)
    mixer_embed: int = struct.field(pytree_node=False, default=32)
    eps_start: float = struct.field(pytree_node=False, default=1.0)
    eps_end: float = struct.field(pytree_node=False, default=0.05)
    eps_decay_episodes: int = struct.field(pytree_node=False, default=3000)
    grad_clip: float = struct.field(pytree_node=False, default=10.0)
    updates_per_step: int = struct.field(pytree_node=False, default=2)  # when TrainConfig says 0
    # n-step TD targets (1 = one-step Q-learning; see bicl.rl.replay.nstep_transition): on
    # dense_3_10 graph 2, 2000 episodes, Bi-CL's T-Reward per seed was -30/-30/-32 at n = 1,
    # -19.5/-16.8/-13.8 at n = 5 and -18.3/-32.5/-24.3 at n = 10 (docs/baselines.md)
    n_step: int = struct.field(pytree_node=False, default=5)
    # LayerNorm in the utility networks and the mixer's state embedding: "on", "off", or
    # "auto" = on for continuous-move tasks only (the route: without it the mixer's TD error
    # diverges; on the graph it made the QMIX baseline worse; docs/baselines.md)
    layer_norm: str = struct.field(pytree_node=False, default="auto")
    # whether the mixer's hypernetworks see the state's time entry (env.time_feature): "on",
    # "off" (zeroed), or "auto" (off whenever time-limit ends are bootstrapped, as for MAPPO's
    # value, ppo.value_time). A feature that grows along every episode is what lets the
    # mixer's gain run away (the graph QMIX diverged with it; docs/baselines.md)
    mixer_time: str = struct.field(pytree_node=False, default="auto")
    # weight of a sample's squared TD error when Q_tot lies above its target (1 = plain
    # QMIX). Below 1 the learner is optimistic, like hysteretic Q-learning (Matignon et al.
    # 2007) or the optimistic weighting of Weighted QMIX (Rashid et al. 2020): a move whose
    # value is pulled down only by a teammate's exploratory move keeps most of its value
    # (docs/quality.md)
    overestimate_weight: float = struct.field(pytree_node=False, default=1.0)
    # n-step windows end before a step where some robot took an exploratory (non-greedy)
    # option, as Watkins's Q(lambda) cuts its trace: the targets are then the greedy team's
    # returns, not returns mixed with teammates' random moves (bicl.rl.replay.nstep_transition)
    cut_at_exploration: bool = struct.field(pytree_node=False, default=False)
    # team exploration: on top of each robot's own epsilon draw, with probability
    # team_explore x epsilon a step is one joint exploratory step: every robot draws a random
    # valid option from one shared noise, so robots with the same options (on the graph: on
    # one node) take the same one and move together. Independent draws almost never move two
    # co-located robots together once epsilon is small; 0 = off
    team_explore: float = struct.field(pytree_node=False, default=0.0)
    # Weighted QMIX (Rashid et al. 2020): "none" = plain QMIX. "central" (CW-QMIX) or
    # "optimistic" (OW-QMIX) add an unrestricted central value Q*(s, u) of the joint option
    # (an MLP over the mixer's state and every robot's one-hot option, central_hidden wide),
    # fitted to the same targets, which it then supplies: y = r + gamma^k Q*_target(s', u'),
    # u' the robots' greedy options at s'. Q_tot's squared error weighs 1 where the sample
    # may be the best joint option and weight_alpha elsewhere: "central" where y beats Q* of
    # the greedy joint option or the sample is that option, "optimistic" where Q_tot < y. A
    # monotonic Q_tot then fits the best joint options first instead of the average over
    # teammates' options that pulls down a move that pays only when made together
    weighting: str = struct.field(pytree_node=False, default="none")
    weight_alpha: float = struct.field(pytree_node=False, default=0.5)
    central_hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(128, 128))


WEIGHTINGS = ("none", "central", "optimistic")


def wqmix_weight(
    weighting: str,
    alpha: float,
    q_tot: jax.Array,
    target: jax.Array,
    q_star_greedy: jax.Array,
    is_greedy: jax.Array,
) -> jax.Array:
    """Weighted QMIX's per-sample weight of Q_tot's squared error (1 for ``"none"``):
    ``"central"``: 1 where ``target > q_star_greedy`` (Q* of the greedy joint option) or the
    sample's joint option is the greedy one, else ``alpha``; ``"optimistic"``: 1 where
    ``q_tot < target``, else ``alpha``."""
    if weighting == "none":
        return jnp.ones_like(target)
    if weighting == "central":
        return jnp.where((target > q_star_greedy) | is_greedy, 1.0, alpha)
    if weighting == "optimistic":
        return jnp.where(q_tot < target, 1.0, alpha)
    raise ValueError(f"qmix.weighting must be one of {', '.join(WEIGHTINGS)}, got {weighting!r}")


@struct.dataclass
class QMIXRecord:
    """What :meth:`QMIX.explore` records of a step (the transition's ``extra``)."""

    options: jax.Array  # int32[n]: the option indices taken
    explored: jax.Array  # bool: some robot's option was a random draw other than its greedy one


@struct.dataclass
class QMIXState:
    params: Any  # {"agent": ..., "mixer": ...}
    target: Any
    opt: optax.OptState
    # Weighted QMIX's central Q* (weighting != "none"), else None, so plain QMIX's state and
    # parameters stay as they were
    central: Any = None
    central_target: Any = None
    central_opt: Any = None


class QMIX:
    """Per-robot utilities + monotonic mixer over ``codec`` actions: the learner, shared by
    Bi-CL's graph upper level and :class:`bicl.algos.qmix.QMIXBaseline`."""

    def __init__(
        self,
        env: Environment,
        codec: QMIXCodec,
        cfg: QMIXConfig,
        gamma: float,
        bootstrap_truncation: bool = True,
    ):
        if not 0.0 < cfg.overestimate_weight <= 1.0:
            raise ValueError(
                f"qmix.overestimate_weight must be in (0, 1], got {cfg.overestimate_weight}"
            )
        if not 0.0 <= cfg.team_explore <= 1.0:
            raise ValueError(f"qmix.team_explore must be in [0, 1], got {cfg.team_explore}")
        if cfg.weighting not in WEIGHTINGS:
            raise ValueError(
                f"qmix.weighting must be one of {', '.join(WEIGHTINGS)}, got {cfg.weighting!r}"
            )
        if not 0.0 < cfg.weight_alpha <= 1.0:
            raise ValueError(f"qmix.weight_alpha must be in (0, 1], got {cfg.weight_alpha}")
        self.env, self.codec, self.cfg, self.gamma = env, codec, cfg, gamma
        continuous = isinstance(env.move_space, ContinuousMoves)
        ln = on_off_auto(cfg.layer_norm, continuous, "qmix.layer_norm")
        self.agent = PerRobot(MLP(cfg.hidden, codec.n_options, layer_norm=ln), env.n_robots)
        self.mixer = QMixer(env.n_robots, cfg.mixer_embed, layer_norm=ln)
        self.tx = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.lr))
        self.weighted = cfg.weighting != "none"
        self.central = MLP(cfg.central_hidden, 1)
        self.mixer_time = on_off_auto(cfg.mixer_time, not bootstrap_truncation, "qmix.mixer_time")

    def mixer_state(self, state) -> jax.Array:
        """The mixer's state input: ``state_vector``, its time entry zeroed unless
        ``mixer_time``."""
        return critic_state(self.env, state, self.mixer_time)

    def init(self, key: jax.Array) -> QMIXState:
        ka, km = jax.random.split(key)
        n = self.env.n_robots
        params = {
            "agent": self.agent.init(ka, jnp.zeros((n, self.env.obs_dim))),
            "mixer": self.mixer.init(km, jnp.zeros((n,)), jnp.zeros((self.env.state_dim,))),
        }
        if not self.weighted:
            return QMIXState(params=params, target=params, opt=self.tx.init(params))
        # its own key (fold_in), so that the agents and the mixer start as plain QMIX's do
        central = self.central.init(
            jax.random.fold_in(key, 1), jnp.zeros((self.env.state_dim + n * self.codec.n_options,))
        )
        return QMIXState(
            params=params,
            target=params,
            opt=self.tx.init(params),
            central=central,
            central_target=central,
            central_opt=self.tx.init(central),
        )

    def q_star(self, central_params, mixer_state: jax.Array, a: jax.Array) -> jax.Array:
        """Weighted QMIX's central value of the joint option ``a`` int[..., n] at the mixer's
        state input ``mixer_state`` [..., state_dim]: float[...]."""
        onehot = jax.nn.one_hot(a, self.codec.n_options).reshape(*a.shape[:-1], -1)
        return self.central.apply(central_params, jnp.concatenate([mixer_state, onehot], -1))[
            ..., 0
        ]

    def epsilon(self, episode: jax.Array) -> jax.Array:
        """Exploration rate, decaying linearly over ``eps_decay_episodes``."""
        c = self.cfg
        frac = jnp.clip(episode / max(c.eps_decay_episodes, 1), 0.0, 1.0)
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    def utilities(self, agent_params, state) -> jax.Array:
        """float[n, A] masked utilities (invalid actions at -1e9)."""
        q = self.agent.apply(agent_params, self.env.observe(state))
        return masked_logits(q, self.codec.mask(self.env, state))

    def greedy_options(self, qs: QMIXState, state) -> jax.Array:
        return jnp.argmax(self.utilities(qs.params["agent"], state), axis=-1).astype(jnp.int32)

    def greedy(self, qs: QMIXState, state, episode=None):
        """Greedy action (``episode`` unused: the upper learners share one signature)."""
        return self.codec.decode(self.env, state, self.greedy_options(qs, state))

    def explore(self, qs: QMIXState, state, key, episode):
        """Epsilon-greedy over valid actions, with ``team_explore`` joint steps:
        ``((x, y or None), QMIXRecord)``."""
        k_u, k_r = jax.random.split(key)
        mask = self.codec.mask(self.env, state)
        rand = jax.random.categorical(k_r, masked_logits(jnp.zeros(mask.shape), mask))
        greedy = self.greedy_options(qs, state)
        eps = self.epsilon(episode)
        take_random = jax.random.uniform(k_u, greedy.shape) < eps
        a = jnp.where(take_random, rand, greedy).astype(jnp.int32)
        if self.cfg.team_explore > 0.0:
            # own keys (fold_in), so that with the option off the draws above stay as they were
            k_t, k_g = jax.random.split(jax.random.fold_in(key, 1))
            # one Gumbel vector for the team: each robot's argmax over its valid options is
            # uniform on them, and robots with the same valid options pick the same one
            g = jax.random.gumbel(k_g, (mask.shape[-1],))
            joint = jnp.argmax(masked_logits(jnp.broadcast_to(g, mask.shape), mask), axis=-1)
            team = jax.random.uniform(k_t) < self.cfg.team_explore * eps
            a = jnp.where(team, joint, a).astype(jnp.int32)
        record = QMIXRecord(options=a, explored=jnp.any(a != greedy))
        return self.codec.decode(self.env, state, a), record

    def window_cut(self):
        """The n-step replay's ``cut`` (:func:`bicl.rl.replay.nstep_transition`): the sampled
        window's exploratory steps when ``cut_at_exploration``, else None."""
        if not self.cfg.cut_at_exploration:
            return None
        return lambda seq: seq.extra.explored

    def q_tot(self, params, state, a) -> jax.Array:
        u = self.utilities(params["agent"], state)
        chosen = jnp.take_along_axis(u, a[:, None], axis=1)[:, 0]
        return self.mixer.apply(params["mixer"], chosen, self.mixer_state(state))

    #: updates form no cycle (see OffPolicyLoop)
    update_period = 1

    def update(
        self,
        qs: QMIXState,
        batch: Transition,
        key: jax.Array,
        phase: int | None = None,
        episode: jax.Array | None = None,
    ):
        """One TD step (double-Q targets) on a batch of transitions whose ``extra`` is the
        :class:`QMIXRecord` :meth:`explore` returned (``discount`` set by an n-step buffer).
        ``phase`` is the caller's update cycle (QMIX has a cycle of 1, so it changes nothing);
        ``episode`` (the training episode) sets the learning-rate decay when ``lr_end != 1``."""
        env = self.env
        w = batch.valid.astype(jnp.float32)
        norm = jnp.maximum(w.sum(), 1.0)

        def inputs(states):  # env features state by state: [B, n, obs], [B, n, A], [B, state]
            return jax.vmap(
                lambda s: (env.observe(s), self.codec.mask(env, s), self.mixer_state(s))
            )(states)

        def q_tot(params, feats, a):
            obs, mask, sv = feats
            # every robot's net once over the batch (networks.PerRobot)
            u = masked_logits(self.agent.apply(params["agent"], obs), mask)  # [B, n, A]
            chosen = jnp.take_along_axis(u, a[..., None], axis=-1)[..., 0]
            return jax.vmap(lambda c, v: self.mixer.apply(params["mixer"], c, v))(chosen, sv)

        now, nxt = inputs(batch.state), inputs(batch.next_state)
        u_next = masked_logits(self.agent.apply(qs.params["agent"], nxt[0]), nxt[1])
        next_a = jnp.argmax(u_next, axis=-1).astype(jnp.int32)
        if self.weighted:  # Weighted QMIX: the central Q* gives the targets
            q_next = self.q_star(qs.central_target, nxt[2], next_a)
        else:
            q_next = q_tot(qs.target, nxt, next_a)
        not_term = 1.0 - batch.terminated.astype(jnp.float32)
        gamma = discount(batch, self.gamma)
        target = jax.lax.stop_gradient(batch.reward + gamma * not_term * q_next)
        options = batch.extra.options
        if self.weighted:
            # the loss repeats this forward pass; XLA merges the two (the compiled update's
            # FLOP count is the same with one pass, docs/performance.md)
            u_now = masked_logits(self.agent.apply(qs.params["agent"], now[0]), now[1])
            greedy = jnp.argmax(u_now, axis=-1).astype(jnp.int32)
            q_star_greedy = self.q_star(qs.central, now[2], greedy)
            is_greedy = jnp.all(options == greedy, axis=-1)
        else:
            q_star_greedy = is_greedy = None

        def loss_fn(p):
            q = q_tot(p, now, options)
            err = q - target
            # optimism: overestimates (err > 0) weigh overestimate_weight, the rest 1
            weight = w * jnp.where(err > 0, self.cfg.overestimate_weight, 1.0)
            if self.weighted:
                weight = weight * jax.lax.stop_gradient(
                    wqmix_weight(
                        self.cfg.weighting,
                        self.cfg.weight_alpha,
                        q,
                        target,
                        q_star_greedy,
                        is_greedy,
                    )
                )
            return jnp.sum(weight * err**2) / norm

        lr = lr_factor(episode, self.cfg.lr_end, self.cfg.lr_decay_episodes)
        loss, grads = jax.value_and_grad(loss_fn)(qs.params)
        upd, opt = self.tx.update(grads, qs.opt, qs.params)
        params = optax.apply_updates(qs.params, scale_updates(upd, lr))
        target_p = soft_update(qs.target, params, self.cfg.tau)
        new = qs.replace(params=params, target=target_p, opt=opt)
        info = {"td_loss": loss}
        if self.weighted:

            def central_loss(cp):
                return jnp.sum(w * (self.q_star(cp, now[2], options) - target) ** 2) / norm

            closs, cgrads = jax.value_and_grad(central_loss)(qs.central)
            cupd, copt = self.tx.update(cgrads, qs.central_opt, qs.central)
            central = optax.apply_updates(qs.central, scale_updates(cupd, lr))
            new = new.replace(
                central=central,
                central_target=soft_update(qs.central_target, central, self.cfg.tau),
                central_opt=copt,
            )
            info["central_loss"] = closs
        return new, info
