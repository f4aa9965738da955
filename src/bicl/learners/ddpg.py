"""MADDPG machinery: independent deterministic actors ``pi^i(o^i)`` and one centralised critic
``Q(s, a)`` over the global state and every robot's action features, with target networks.

By default the learner is **TD3** (Fujimoto et al., 2018) inside that MADDPG structure: twin
critics whose minimum is the TD target and delayed actor / target updates
(``DDPGConfig.twin_critic = True``, ``policy_delay = 2``); ``twin_critic = False`` and
``policy_delay = 1`` give plain DDPG. The class keeps the name :class:`DDPG`.

What an "action" is comes from a codec, so the same learner is Bi-CL's route upper level
(action = velocity only, :class:`VelocityCodec`) and the MADDPG baseline (velocity + a
Gumbel-softmax guard: :class:`bicl.learners.codecs.GumbelGuardCodec`).
"""

from __future__ import annotations

import copy
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import optax
from flax import struct

from bicl.rl.features import critic_state, on_off_auto
from bicl.rl.networks import MLP, PerRobot, Shared, lr_factor, scale_updates, soft_update
from bicl.rl.replay import discount
from bicl.rl.transition import Transition
from bicl.tasks.protocol import ContinuousMoves, Environment


class DDPGCodec(Protocol):
    """Maps actor outputs to env actions and to the critic's action features."""

    raw_dim: int  # actor output width per robot
    feature_dim: int  # critic feature width per robot
    velocity_dim: int  # leading feature columns that are velocities in [-1, 1]

    def features(self, env: Environment, state: Any, raw: jax.Array, key: jax.Array):
        """Differentiable critic features [n, feature_dim] of the actor output (policy)."""

    def explore(self, env: Environment, state: Any, raw: jax.Array, key: jax.Array, noise, uniform):
        """Exploratory env action ``(x, y or None)`` and its critic features [n, f]: Gaussian
        noise of std ``noise``, and with probability ``uniform`` a uniform draw instead."""

    def greedy(self, env: Environment, state: Any, raw: jax.Array):
        """Deterministic env action ``(x, y or None)`` for evaluation."""


class VelocityCodec:
    """Action = velocity ``x = v_max snap(clip((1 + margin) tanh(raw), -1, 1))``; features
    ``x / v_max``; Gaussian exploration mixed with uniform draws over the whole range.

    With ``margin = 0`` the top speed needs a saturated ``tanh``, which the actor's
    pre-activation penalty pulls back from (the actor settles a little below ``v_max``); a
    margin > 0 makes ``+-v_max`` reachable at ``|tanh(raw)| = 1 / (1 + margin)``.

    ``stop_band = b > 0`` makes the stop reachable too: a route robot guards best at speed
    exactly 0 (its guard factor is linear in ``|x|``), an interior point a continuous actor
    only ever approaches. ``snap(u) = sign(u) max(|u| - b, 0) / (1 - b)`` sends every unit
    velocity within ``+-b`` to an exact stop and the rest linearly onto the whole range; its
    gradient is passed straight through (slope ``1 / (1 - b)`` everywhere), so an actor inside
    the band still sees the critic's slope. ``b = 0``: no snap.
    """

    raw_dim = 1
    feature_dim = 1
    velocity_dim = 1  # the leading feature columns that are velocities (target smoothing)

    def __init__(self, env: Environment, margin: float = 0.0, stop_band: float = 0.0):
        space = env.move_space
        if not isinstance(space, ContinuousMoves):
            raise TypeError("VelocityCodec needs a task with continuous moves")
        if margin < 0:
            raise ValueError(f"velocity margin must be >= 0, got {margin}")
        if not 0.0 <= stop_band < 1.0:
            raise ValueError(f"stop band must be in [0, 1), got {stop_band}")
        self.v_max, self.margin, self.stop_band = space.high, margin, stop_band
        self.band_open = 1.0  # the share of stop_band in force (see widened)

    def widened(self, frac: jax.Array) -> VelocityCodec:
        """This codec with ``frac`` (in [0, 1], traced) of its stop band in force: the band
        that ``DDPGConfig.stop_band_episodes`` opens over the first episodes."""
        new = copy.copy(self)
        new.band_open = frac
        return new

    def _snap(self, u):
        if self.stop_band == 0.0:
            return u
        b = self.stop_band * self.band_open
        hard = jnp.sign(u) * jnp.maximum(jnp.abs(u) - b, 0.0) / (1.0 - b)
        return u / (1.0 - b) + jax.lax.stop_gradient(hard - u / (1.0 - b))

    def _unit(self, raw):
        return jnp.clip((1.0 + self.margin) * jnp.tanh(raw), -1.0, 1.0)

    def features(self, env, state, raw, key):
        return self._snap(self._unit(raw))

    def explore(self, env, state, raw, key, noise, uniform):
        k_n, k_u, k_p = jax.random.split(key, 3)
        u = jnp.clip(self._unit(raw) + noise * jax.random.normal(k_n, raw.shape), -1.0, 1.0)
        # Gaussian noise around a saturated actor (e.g. -v_max against the start wall, where
        # every velocity <= 0 is the same move) never tries the other side, so the critic has
        # no slope to lead the actor out; uniform draws give it one
        u = jnp.where(
            jax.random.uniform(k_p, raw.shape) < uniform,
            jax.random.uniform(k_u, raw.shape, minval=-1.0, maxval=1.0),
            u,
        )
        u = self._snap(u)
        return (self.v_max * u[:, 0], None), u

    def greedy(self, env, state, raw):
        return self.v_max * self.features(env, state, raw, None)[:, 0], None

    def hold(self, action, feats, held, value):
        """``explore``'s action and features with the velocity of each robot where ``held``
        (bool [n]) replaced by ``value`` (unit velocities [n], drawn before the snap)."""
        u = jnp.where(held[:, None], self._snap(value)[:, None], feats)
        return (self.v_max * u[:, 0], action[1]), u


def hold_plan(key: jax.Array, t: jax.Array, n: int, hold_steps: int, prob, team: bool = False):
    """Temporally extended exploration for one episode (see ``DDPGConfig.hold_prob``): at step
    ``t`` of the episode whose key is ``key``, which of the ``n`` robots hold a velocity
    (bool [n]) and which (unit velocities [n], uniform on [-1, 1]).

    Each robot's episode is cut into blocks of a length drawn per robot from 1..hold_steps,
    starting at a random phase; a block is held with probability ``prob`` and then keeps one
    uniform draw for every step in it. Everything derives from ``key`` and ``t``, so the
    collection loop only carries one key per episode. ``team``: one plan for the whole team
    (the single-robot plan of ``key``, shared by all ``n``)."""
    if team:
        held, value = hold_plan(key, t, 1, hold_steps, prob)
        return jnp.broadcast_to(held, (n,)), jnp.broadcast_to(value, (n,))
    k_len, k_off, k_blk = jax.random.split(key, 3)
    length = jax.random.randint(k_len, (n,), 1, hold_steps + 1)
    offset = jax.random.randint(k_off, (n,), 0, length)
    block = (t + offset) // length

    def one(i, b):
        k_p, k_v = jax.random.split(jax.random.fold_in(jax.random.fold_in(k_blk, i), b))
        return jax.random.uniform(k_p) < prob, jax.random.uniform(k_v, minval=-1.0, maxval=1.0)

    return jax.vmap(one)(jnp.arange(n), block)


@struct.dataclass
class DDPGConfig:
    """Hyper-parameters of the actor-critic learner (defaults shared by Bi-CL and MADDPG)."""

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(64, 64))
    # the critics' own hidden widths; () = the same as ``hidden`` (the actors keep ``hidden``:
    # a wider critic refines the values the actors climb without slowing the rollouts)
    critic_hidden: tuple[int, ...] = struct.field(pytree_node=False, default=())
    actor_lr: float = struct.field(pytree_node=False, default=1e-3)
    critic_lr: float = struct.field(pytree_node=False, default=1e-3)
    tau: float = struct.field(pytree_node=False, default=0.01)
    noise_start: float = struct.field(pytree_node=False, default=0.5)  # std, fraction of range
    noise_end: float = struct.field(pytree_node=False, default=0.05)
    noise_decay_episodes: int = struct.field(pytree_node=False, default=3000)
    # probability of a uniform exploratory velocity per robot and step at the start; it decays
    # with the noise std (uniform_prob * noise / noise_start)
    uniform_prob: float = struct.field(pytree_node=False, default=0.2)
    grad_clip: float = struct.field(pytree_node=False, default=10.0)
    # penalty on the actors' pre-activations (as in the MADDPG reference code): keeps tanh out
    # of saturation, where the critic's gradient cannot move the actor any more
    preact_reg: float = struct.field(pytree_node=False, default=1e-3)
    updates_per_step: int = struct.field(pytree_node=False, default=8)  # when TrainConfig says 0
    # from episode late_from_episode on, late_updates_per_step updates per lock-step step
    # instead (0 = one rate throughout): more updates once the team has crossed, where the
    # curve climbs slowly at the noise floor, without the early overestimate that more
    # updates from the start feed (docs/quality.md)
    late_updates_per_step: int = struct.field(pytree_node=False, default=0)
    late_from_episode: int = struct.field(pytree_node=False, default=3000)
    # TD3's fixes for DDPG (Fujimoto et al. 2018), kept inside the MADDPG structure: two
    # critics whose minimum is the TD target (curbs the overestimation the actors exploit),
    # and actor / target updates every ``policy_delay`` critic updates
    twin_critic: bool = struct.field(pytree_node=False, default=True)
    policy_delay: int = struct.field(pytree_node=False, default=2)
    # n-step TD targets for the critics (1 = one-step); see bicl.rl.replay.nstep_transition
    n_step: int = struct.field(pytree_node=False, default=1)
    # TD3's target policy smoothing: Gaussian noise of this std (fraction of the velocity
    # range), clipped to +-target_noise_clip, on the target actors' velocities in the TD
    # target; 0 = off
    target_noise: float = struct.field(pytree_node=False, default=0.0)
    target_noise_clip: float = struct.field(pytree_node=False, default=0.5)
    # velocity map x = v_max clip((1 + margin) tanh(raw), -1, 1): 0 = plain tanh (see
    # VelocityCodec)
    velocity_margin: float = struct.field(pytree_node=False, default=0.0)
    # unit velocities within +-stop_band execute as an exact stop, the rest spread over the
    # whole range (see VelocityCodec); 0 = no band
    stop_band: float = struct.field(pytree_node=False, default=0.0)
    # the band opens linearly from none at episode 0 to the whole stop_band at this episode,
    # in exploration, the updates and the greedy policy alike (0 = the whole band from the
    # start). A full band from the start makes an untrained actor, whose velocities lie near
    # 0, stand still (docs/quality.md)
    stop_band_episodes: int = struct.field(pytree_node=False, default=0)
    # whether the critics see the state's time entry (env.time_feature): "on", "off" (zeroed)
    # or "auto" (off whenever time-limit ends are bootstrapped: the value is then the same at
    # every time, as for qmix.mixer_time and ppo.value_time)
    critic_time: str = struct.field(pytree_node=False, default="on")
    # learning rates (actor and critic) fall linearly to lr_end x their value at episode
    # lr_decay_episodes (networks.lr_factor); lr_end = 1 = constant
    lr_end: float = struct.field(pytree_node=False, default=1.0)
    lr_decay_episodes: int = struct.field(pytree_node=False, default=6000)
    # LayerNorm before each hidden ReLU of the critics (as RLPD / PQN use to keep TD stable
    # at many updates per transition); the actors stay plain
    critic_layer_norm: bool = struct.field(pytree_node=False, default=False)
    # grid actor search: on each actor step, every robot's velocity is also tried at this many
    # evenly spaced points of [-v_max, v_max] (the teammates' at their actors' values); where
    # the critic's best point beats the actor's own velocity, the actor is also pulled towards
    # it (squared error in units of v_max, weight grid_weight). The policy gradient alone only
    # climbs the critic's nearest hill; 0 = off
    grid_points: int = struct.field(pytree_node=False, default=0)
    grid_weight: float = struct.field(pytree_node=False, default=1.0)
    # temporally extended exploration (as epsilon-z-greedy, Dabney et al. 2021): each robot's
    # episode is cut into blocks of 1..hold_steps steps (length and phase drawn per robot and
    # episode); a block is held with probability hold_prob (decaying with the noise std, as
    # uniform_prob) and keeps one uniform velocity throughout. A stop that must last several
    # steps to pay (guarding while teammates pass) is then tried as one decision; per-step
    # draws rarely string one together. 0 = off; Bi-CL's velocity upper level only
    hold_prob: float = struct.field(pytree_node=False, default=0.0)
    hold_steps: int = struct.field(pytree_node=False, default=4)
    # held exploration for the whole team at once: one block plan and one velocity shared by
    # every robot. A team standing at the start is an equilibrium that no robot, nor any
    # group short of the whole team, gains by leaving (docs/quality.md); independent draws
    # almost never carry every robot across together. No effect at hold_prob 0 (nothing is
    # held), so hold_prob=0 alone turns holding off
    hold_team: bool = struct.field(pytree_node=False, default=False)
    # hold only while the team is stuck: in an iteration right after one whose episodes all
    # ran to the time limit (no arrival), and not otherwise. A team that stands at the start
    # then tries moves together until it crosses, and a team that crosses explores as without
    # holding; needs hold_prob > 0
    hold_when_stuck: bool = struct.field(pytree_node=False, default=False)
    # which actor the greedy policy (evaluation, the deployed team) runs: "target", the
    # Polyak average of the online actor (rate tau) that the TD targets use; "average", a
    # slower Polyak average (rate average_tau) kept for the greedy policy alone; or "online".
    # Training is the same every way. The target scored higher than the online actor on
    # every route preset measured, for Bi-CL and MADDPG alike (docs/quality.md)
    eval_actor: str = struct.field(pytree_node=False, default="target")
    average_tau: float = struct.field(pytree_node=False, default=1e-3)
    # one actor network that every robot runs on its own observation (parameter sharing,
    # networks.Shared) instead of one network per robot; execution stays decentralised
    share_actor: bool = struct.field(pytree_node=False, default=False)


@struct.dataclass
class DDPGState:
    actor: Any
    actor_target: Any
    critic: Any
    critic_target: Any
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    updates: jax.Array  # critic updates so far (paces the delayed actor updates)
    # the greedy policy's own average of the actor (eval_actor = "average"), else None, so
    # the state (and its checkpoints) are as before for the other settings
    actor_average: Any = None
    # hold_when_stuck: whether every episode of the last iteration ran to the time limit
    # (bool []), else None (the state as before for the other settings)
    stuck: Any = None


class DDPG:
    """Actors + centralised critic over ``codec`` actions: TD3 by default (twin critics,
    delayed policy updates; see the module docstring), plain DDPG with ``twin_critic = False``
    and ``policy_delay = 1``."""

    def __init__(
        self,
        env: Environment,
        codec: DDPGCodec,
        cfg: DDPGConfig,
        gamma: float,
        bootstrap_truncation: bool = True,
    ):
        self.env, self.codec, self.cfg, self.gamma = env, codec, cfg, gamma
        auto = not bootstrap_truncation
        self.critic_time = on_off_auto(cfg.critic_time, auto, "ddpg.critic_time")
        if cfg.eval_actor not in ("online", "target", "average"):
            raise ValueError(
                f"ddpg.eval_actor must be online, target or average, got {cfg.eval_actor!r}"
            )
        if not 0.0 < cfg.average_tau <= 1.0:
            raise ValueError(f"ddpg.average_tau must be in (0, 1], got {cfg.average_tau}")
        stack = Shared if cfg.share_actor else PerRobot
        self.actor = stack(MLP(cfg.hidden, codec.raw_dim, out_scale=0.1), env.n_robots)
        critic_hidden = tuple(cfg.critic_hidden) or tuple(cfg.hidden)
        if not all(isinstance(w, int) and not isinstance(w, bool) and w > 0 for w in critic_hidden):
            raise ValueError(
                f"ddpg.critic_hidden must be positive integer widths, got {list(cfg.critic_hidden)}"
            )
        self.critic = MLP(critic_hidden, 1, layer_norm=cfg.critic_layer_norm)
        # flatten: one fused Adam update over a single vector instead of one per leaf (the
        # same arithmetic, far fewer small XLA CPU ops on the per-step update path)
        self.actor_tx = optax.flatten(
            optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.actor_lr))
        )
        self.critic_tx = optax.flatten(
            optax.chain(optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.critic_lr))
        )
        self.critic_in = env.state_dim + env.n_robots * codec.feature_dim
        if cfg.grid_points == 1 or cfg.grid_points < 0:
            raise ValueError(f"ddpg.grid_points must be 0 (off) or >= 2, got {cfg.grid_points}")
        if cfg.grid_weight < 0:
            raise ValueError(f"ddpg.grid_weight must be >= 0, got {cfg.grid_weight}")
        if cfg.grid_points and codec.velocity_dim != 1:
            raise ValueError("ddpg.grid_points needs one velocity column per robot")
        if not 0.0 <= cfg.hold_prob <= 1.0:
            raise ValueError(f"ddpg.hold_prob must be in [0, 1], got {cfg.hold_prob}")
        if cfg.late_updates_per_step < 0 or cfg.late_from_episode < 0:
            raise ValueError(
                "ddpg.late_updates_per_step and ddpg.late_from_episode must be >= 0, got "
                f"{cfg.late_updates_per_step} and {cfg.late_from_episode}"
            )
        if cfg.hold_steps < 1:
            raise ValueError(f"ddpg.hold_steps must be >= 1, got {cfg.hold_steps}")
        if cfg.hold_when_stuck and cfg.hold_prob <= 0:
            raise ValueError("ddpg.hold_when_stuck needs ddpg.hold_prob > 0 (nothing to hold)")
        if cfg.hold_prob > 0 and not hasattr(codec, "hold"):
            raise ValueError("ddpg.hold_prob needs velocity-only actions (Bi-CL's upper level)")
        if cfg.stop_band_episodes < 0:
            raise ValueError(f"ddpg.stop_band_episodes must be >= 0, got {cfg.stop_band_episodes}")
        if cfg.stop_band_episodes and not cfg.stop_band > 0:
            raise ValueError("ddpg.stop_band_episodes needs ddpg.stop_band > 0 (no band to open)")

    def window_cut(self):
        """None: n-step windows are never cut (Gaussian noise is on every step, so no step is
        greedy; see :meth:`bicl.learners.qmix.QMIX.window_cut`)."""
        return None

    def init(self, key: jax.Array) -> DDPGState:
        ka, kc = jax.random.split(key)
        actor = self.actor.init(ka, jnp.zeros((self.env.n_robots, self.env.obs_dim)))
        zeros = jnp.zeros((self.critic_in,))
        if self.cfg.twin_critic:  # two independent critics, stacked on a leading axis
            critic = jax.vmap(lambda k: self.critic.init(k, zeros))(jax.random.split(kc))
        else:
            critic = self.critic.init(kc, zeros)
        return DDPGState(
            actor=actor,
            actor_target=actor,
            critic=critic,
            critic_target=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            updates=jnp.zeros((), jnp.int32),
            actor_average=actor if self.cfg.eval_actor == "average" else None,
            stuck=jnp.zeros((), bool) if self.cfg.hold_when_stuck else None,
        )

    def after_iteration(self, ds: DDPGState, timed_out: jax.Array) -> DDPGState:
        """The state after a collection iteration; ``timed_out`` (bool []): every episode of
        it ran to the time limit. Only ``hold_when_stuck`` keeps it."""
        return ds.replace(stuck=timed_out) if self.cfg.hold_when_stuck else ds

    def noise(self, episode: jax.Array) -> jax.Array:
        """Exploration std, decaying linearly over ``noise_decay_episodes``."""
        c = self.cfg
        frac = jnp.clip(episode / max(c.noise_decay_episodes, 1), 0.0, 1.0)
        return c.noise_start + frac * (c.noise_end - c.noise_start)

    def codec_at(self, episode: jax.Array | None):
        """The codec at training episode ``episode``: with ``stop_band_episodes`` its stop
        band opened that far (see ``DDPGConfig.stop_band_episodes``), else the codec itself."""
        n = self.cfg.stop_band_episodes
        if n == 0:
            return self.codec
        if episode is None:
            raise ValueError("an opening stop band (ddpg.stop_band_episodes > 0) needs the episode")
        return self.codec.widened(jnp.clip(jnp.asarray(episode, jnp.float32) / n, 0.0, 1.0))

    def raw(self, actor_params, state) -> jax.Array:
        return self.actor.apply(actor_params, self.env.observe(state))

    @property
    def episodic(self) -> bool:
        """Whether :meth:`explore` needs the episode's context (``hold_prob > 0``)."""
        return self.cfg.hold_prob > 0

    def explore(self, ds: DDPGState, state, key, episode, context=None):
        """Exploratory action of one env state: ``((x, y or None), features)``.

        ``context``: ``(episode key, step)`` of the episode, needed when :attr:`episodic`
        (the held velocities of :func:`hold_plan`)."""
        noise = self.noise(episode)
        uniform = self.cfg.uniform_prob * noise / max(self.cfg.noise_start, 1e-8)
        codec = self.codec_at(episode)
        action, feats = codec.explore(
            self.env, state, self.raw(ds.actor, state), key, noise, uniform
        )
        if not self.episodic:
            return action, feats
        ep_key, t = context
        prob = self.cfg.hold_prob * noise / max(self.cfg.noise_start, 1e-8)
        if self.cfg.hold_when_stuck:
            prob = jnp.where(ds.stuck, prob, 0.0)
        held, value = hold_plan(
            ep_key, t, self.env.n_robots, self.cfg.hold_steps, prob, self.cfg.hold_team
        )
        return codec.hold(action, feats, held, value)

    def greedy(self, ds: DDPGState, state, episode: jax.Array | None = None):
        """Deterministic action of the actor ``eval_actor`` names (``episode``: the training
        episode, needed with ``stop_band_episodes``)."""
        which = {"target": ds.actor_target, "average": ds.actor_average, "online": ds.actor}
        actor = which[self.cfg.eval_actor]
        return self.codec_at(episode).greedy(self.env, state, self.raw(actor, state))

    def critic_state(self, state) -> jax.Array:
        """The critics' state input: ``state_vector``, its time entry zeroed unless
        ``critic_time``."""
        return critic_state(self.env, state, self.critic_time)

    def qs(self, critic_params, state, feats) -> jax.Array:
        """Every critic's value: [2] with twin critics, [1] otherwise."""
        inp = jnp.concatenate([self.critic_state(state), feats.reshape(-1)])
        if self.cfg.twin_critic:
            return jax.vmap(lambda p: self.critic.apply(p, inp))(critic_params)[:, 0]
        return self.critic.apply(critic_params, inp)

    def q(self, critic_params, state, feats) -> jax.Array:
        """The value the actors ascend (the first critic)."""
        inp = jnp.concatenate([self.critic_state(state), feats.reshape(-1)])
        if self.cfg.twin_critic:
            # only the first critic's parameters: the actor step then evaluates and
            # differentiates one critic, not both (12% of a Bi-CL route actor update)
            critic_params = jax.tree.map(lambda a: a[0], critic_params)
        return self.critic.apply(critic_params, inp)[0]

    def grid_best(self, critic_params, state, feats: jax.Array):
        """Per robot, the best of ``grid_points`` velocities by the first critic, the others'
        features held at ``feats`` [n, f]: ``(velocity [n], its value [n], value of feats)``."""
        grid = jnp.linspace(-1.0, 1.0, self.cfg.grid_points)
        n = self.env.n_robots

        def value(i, g):
            return self.q(critic_params, state, feats.at[i, 0].set(g))

        qg = jax.vmap(lambda i: jax.vmap(lambda g: value(i, g))(grid))(jnp.arange(n))  # [n, G]
        best = jnp.argmax(qg, axis=1)
        return grid[best], qg.max(axis=1), self.q(critic_params, state, feats)

    def grid_pull(self, critic_params, state, feats: jax.Array) -> jax.Array:
        """Squared distance of each robot's velocity feature to its grid best, summed over the
        robots whose grid best beats the actors' joint action (see ``DDPGConfig.grid_points``);
        the target and the comparison carry no gradient."""
        target, q_best, q_now = jax.lax.stop_gradient(
            self.grid_best(critic_params, state, jax.lax.stop_gradient(feats))
        )
        better = (q_best > q_now).astype(feats.dtype)
        return jnp.sum(better * (feats[:, 0] - target) ** 2)

    def _smooth(self, feats: jax.Array, key: jax.Array) -> jax.Array:
        """TD3's target policy smoothing of the velocity columns of ``feats`` [B, n, f]."""
        vd, c = self.codec.velocity_dim, self.cfg
        eps = c.target_noise * jax.random.normal(key, feats[..., :vd].shape)
        eps = jnp.clip(eps, -c.target_noise_clip, c.target_noise_clip)
        return feats.at[..., :vd].set(jnp.clip(feats[..., :vd] + eps, -1.0, 1.0))

    @property
    def update_period(self) -> int:
        """Updates per actor step (the loop groups updates by this cycle)."""
        return max(self.cfg.policy_delay, 1)

    def update(
        self,
        ds: DDPGState,
        batch: Transition,
        key: jax.Array,
        phase: int | None = None,
        episode: jax.Array | None = None,
    ):
        """One critic step and (every ``policy_delay``-th update) one actor step on a batch of
        transitions whose ``extra`` is the codec's action features (what :meth:`explore`
        returned). Returns the new state and losses. ``episode`` (the training episode) sets
        the learning-rate decay when ``lr_end != 1`` and how far the stop band is open with
        ``stop_band_episodes``.

        ``phase`` (static, ``updates mod policy_delay`` when the caller knows it) lets the
        update skip the actor's work on the updates where it would be discarded; ``None``
        decides from ``ds.updates`` at run time (computing, then discarding, the actor step).
        Both give the same states up to float rounding (XLA fuses the two programs
        differently). With ``phase`` the reported actor loss is scaled by
        ``policy_delay`` on actor steps and 0 otherwise, so its mean over a cycle is the mean
        actor loss."""
        env = self.env
        w = batch.valid.astype(jnp.float32)
        norm = jnp.maximum(w.sum(), 1.0)
        B = w.shape[0]
        k_next, k_pol = jax.random.split(key)
        k_smooth = jax.random.fold_in(k_next, 1)  # a new key only when smoothing is on
        codec = self.codec_at(episode)

        # observations state by state, then every actor once over the batch ([B, n, ...])
        raw_next = self.actor.apply(ds.actor_target, jax.vmap(env.observe)(batch.next_state))
        nf = jax.vmap(lambda s, r, k: codec.features(env, s, r, k))(
            batch.next_state, raw_next, jax.random.split(k_next, B)
        )
        if self.cfg.target_noise > 0:
            nf = self._smooth(nf, k_smooth)
        q_next = jax.vmap(lambda s, f: self.qs(ds.critic_target, s, f).min())(batch.next_state, nf)
        not_term = 1.0 - batch.terminated.astype(jnp.float32)
        gamma = discount(batch, self.gamma)
        target = jax.lax.stop_gradient(batch.reward + gamma * not_term * q_next)

        def critic_loss(cp):
            q = jax.vmap(lambda s, f: self.qs(cp, s, f))(batch.state, batch.extra)
            return jnp.sum(w[:, None] * (q - target[:, None]) ** 2) / norm

        c_loss, c_grad = jax.value_and_grad(critic_loss)(ds.critic)
        c_upd, c_opt = self.critic_tx.update(c_grad, ds.critic_opt, ds.critic)
        lr = lr_factor(episode, self.cfg.lr_end, self.cfg.lr_decay_episodes)
        c_upd = scale_updates(c_upd, lr)
        critic = optax.apply_updates(ds.critic, c_upd)

        obs = jax.vmap(env.observe)(batch.state)  # [B, n, obs_dim]: no parameters in it

        def actor_loss(ap):
            raw = self.actor.apply(ap, obs)  # [B, n, raw_dim]

            def one(s, r, k):
                feats = codec.features(env, s, r, k)
                grid = self.grid_pull(critic, s, feats) if self.cfg.grid_points else jnp.zeros(())
                return self.q(critic, s, feats), jnp.mean(r**2), grid

            q, reg, pull = jax.vmap(one)(batch.state, raw, jax.random.split(k_pol, B))
            loss = -jnp.sum(w * q) + self.cfg.preact_reg * jnp.sum(w * reg)
            if self.cfg.grid_points:
                loss = loss + self.cfg.grid_weight * jnp.sum(w * pull)
            return loss / norm

        period = self.update_period
        if phase is not None and phase != 0:  # a critic-only update of the cycle
            new = ds.replace(critic=critic, critic_opt=c_opt, updates=ds.updates + 1)
            return new, {"critic_loss": c_loss, "actor_loss": jnp.zeros_like(c_loss)}
        a_loss, a_grad = jax.value_and_grad(actor_loss)(ds.actor)
        a_upd, a_opt = self.actor_tx.update(a_grad, ds.actor_opt, ds.actor)
        a_upd = scale_updates(a_upd, lr)
        actor = optax.apply_updates(ds.actor, a_upd)
        if phase is not None:
            a_loss = a_loss * period
        # delayed policy: actor and both targets move every policy_delay-th update only
        move = True if phase is not None else (ds.updates % period) == 0

        def pick(new_tree, old_tree):
            return jax.tree.map(lambda a, b: jnp.where(move, a, b), new_tree, old_tree)

        actor, a_opt = pick(actor, ds.actor), pick(a_opt, ds.actor_opt)
        new = ds.replace(  # fields the update does not touch (``stuck``) are kept
            actor=actor,
            actor_target=pick(soft_update(ds.actor_target, actor, self.cfg.tau), ds.actor_target),
            critic=critic,
            critic_target=pick(
                soft_update(ds.critic_target, critic, self.cfg.tau), ds.critic_target
            ),
            actor_opt=a_opt,
            critic_opt=c_opt,
            updates=ds.updates + 1,
            actor_average=None
            if ds.actor_average is None
            else pick(soft_update(ds.actor_average, actor, self.cfg.average_tau), ds.actor_average),
        )
        return new, {"critic_loss": c_loss, "actor_loss": a_loss}
