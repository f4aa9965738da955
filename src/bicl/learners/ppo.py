"""MAPPO machinery (Yu et al., 2022): independent stochastic actors ``pi^i(a^i | o^i)``, one
centralised value function ``V(s)`` over the global state, GAE advantages, the clipped surrogate
objective with an entropy bonus, ``epochs x minibatches`` updates per batch of episodes.

What an action is comes from a codec (:mod:`bicl.learners.codecs`): a Gaussian velocity followed
by a masked guard on the route task, a masked categorical over move x guard on the graph task.
Each robot has its own PPO ratio (per-agent clipping, as in MAPPO), sharing the team advantage.
"""

from __future__ import annotations

import math
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import optax
from flax import struct

from bicl.rl.features import critic_state, on_off_auto
from bicl.rl.networks import MLP, PerRobot
from bicl.rl.transition import Transition
from bicl.tasks.protocol import Environment


class PPOCodec(Protocol):
    """A stochastic per-robot policy head over actor outputs."""

    raw_dim: int  # actor network output width per robot
    n_std: int  # state-independent log-std parameters per robot, appended to the raw output

    def sample(self, env: Environment, state: Any, raw: jax.Array, key: jax.Array, noise_key=None):
        """``((x, y), record)``: env action and what ``log_prob`` needs (a pytree of [n]);
        ``noise_key`` (optional) draws the continuous part's noise, for correlated noise."""

    def log_prob(self, env: Environment, state: Any, raw: jax.Array, record: Any):
        """``(log pi^i(record), entropy^i)``, both float[n]."""

    def greedy(self, env: Environment, state: Any, raw: jax.Array):
        """The policy's mode ``(x, y)`` (decentralised evaluation)."""


@struct.dataclass
class PPOConfig:
    """Hyper-parameters of the MAPPO learner.

    Learning rates: 5e-4 for actor and critic, MAPPO's published default and Bi-CL's QMIX rate
    (a PPO step size is not the same quantity as DDPG's per-transition step, so Bi-CL's 1e-3
    actor-critic rate is not directly comparable).
    """

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(64, 64))
    actor_lr: float = struct.field(pytree_node=False, default=5e-4)
    critic_lr: float = struct.field(pytree_node=False, default=5e-4)
    gae_lambda: float = struct.field(pytree_node=False, default=0.95)
    clip_eps: float = struct.field(pytree_node=False, default=0.2)
    epochs: int = struct.field(pytree_node=False, default=4)
    minibatches: int = struct.field(pytree_node=False, default=4)
    ent_coef: float = struct.field(pytree_node=False, default=0.01)
    grad_clip: float = struct.field(pytree_node=False, default=10.0)
    # initial std of Gaussian heads, in units of the move range (v_max)
    init_std: float = struct.field(pytree_node=False, default=1.0)
    normalise_advantages: bool = struct.field(pytree_node=False, default=True)
    # steps that share one draw of the Gaussian (velocity) noise within an episode: 1 = white
    # noise; 0 = one draw per episode (gSDE with constant features, Raffin et al. 2022)
    noise_period: int = struct.field(pytree_node=False, default=0)
    # does V(s) see the time feature? auto: not when bootstrapping through time-limit ends,
    # where a time input lets level and slope trade off and the value diverged (route: value
    # loss 1e6 after 2000 episodes)
    value_time: str = struct.field(pytree_node=False, default="auto")


@struct.dataclass
class Sampled:
    """What :meth:`PPO.sample` records of an action: the codec's record and its log-prob."""

    record: Any
    logp: jax.Array


@struct.dataclass
class PPOState:
    actor: Any  # {"net": per-robot params, "log_std": float[n, max(n_std, 1)]}
    critic: Any
    actor_opt: optax.OptState
    critic_opt: optax.OptState


def gae(reward, value, next_value, terminated, ended, active, gamma: float, lam: float):
    """Generalised advantage estimation over a time-major batch (leading axis ``T``).

    ``terminated[t]``: ``s_{t+1}`` is terminal (no bootstrap); ``ended[t]``: the episode ended at
    ``s_{t+1}`` (terminated or truncated), so the recursion stops there, while a truncation still
    bootstraps from ``V(s_{t+1})``; ``active[t]``: step ``t`` is real (padding gets advantage 0).
    Returns ``(advantages, value targets)``.
    """
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    delta = f(reward) + gamma * (1.0 - f(terminated)) * f(next_value) - f(value)

    def back(carry, inp):
        d, end, act = inp
        adv = jnp.where(act, d + gamma * lam * (1.0 - end) * carry, 0.0)
        return adv, adv

    _, adv = jax.lax.scan(
        back, jnp.zeros_like(delta[0]), (delta, f(ended), jnp.asarray(active)), reverse=True
    )
    return adv, adv + f(value)


class PPO:
    """Per-robot actors over ``codec`` actions + a centralised value function."""

    def __init__(
        self,
        env: Environment,
        codec: PPOCodec,
        cfg: PPOConfig,
        gamma: float,
        bootstrap_truncation: bool = True,
    ):
        if cfg.epochs < 1 or cfg.minibatches < 1:
            raise ValueError("ppo epochs and minibatches must be >= 1")
        if cfg.init_std <= 0:
            raise ValueError(f"ppo init_std must be > 0, got {cfg.init_std}")
        self.env, self.codec, self.cfg, self.gamma = env, codec, cfg, gamma
        # auto: time-unaware when bootstrapping through time-limit ends (Pardo et al., 2018)
        self.value_time = on_off_auto(cfg.value_time, not bootstrap_truncation, "ppo.value_time")
        self.actor = PerRobot(MLP(cfg.hidden, codec.raw_dim, out_scale=0.01), env.n_robots)
        self.critic = MLP(cfg.hidden, 1)
        self.actor_tx = optax.chain(
            optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.actor_lr)
        )
        self.critic_tx = optax.chain(
            optax.clip_by_global_norm(cfg.grad_clip), optax.adam(cfg.critic_lr)
        )

    def init(self, key: jax.Array) -> PPOState:
        ka, kc = jax.random.split(key)
        n = self.env.n_robots
        actor = {
            "net": self.actor.init(ka, jnp.zeros((n, self.env.obs_dim))),
            # at least one column: checkpoints cannot store zero-size arrays (a purely
            # discrete head uses none of it; ``raw`` slices it to n_std columns)
            "log_std": jnp.full(
                (n, max(self.codec.n_std, 1)), math.log(self.cfg.init_std), jnp.float32
            ),
        }
        critic = self.critic.init(kc, jnp.zeros((self.env.state_dim,)))
        return PPOState(
            actor=actor,
            critic=critic,
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
        )

    def raw(self, actor_params, state) -> jax.Array:
        """float[n, raw_dim + n_std]: network outputs, then the log-std parameters."""
        out = self.actor.apply(actor_params["net"], self.env.observe(state))
        log_std = actor_params["log_std"][:, : self.codec.n_std]
        return jnp.concatenate([out, log_std], axis=1)

    def value(self, critic_params, state) -> jax.Array:
        return self.critic.apply(critic_params, critic_state(self.env, state, self.value_time))[0]

    def sample(self, ps: PPOState, state, key, noise_key=None):
        """Exploratory action of one env state: ``((x, y), Sampled(record, logp))``.

        ``noise_key`` (see ``PPOConfig.noise_period``) draws the Gaussian noise; the ratio
        still uses the per-step marginal ``N(mu(o), sigma)``, as gSDE does (Raffin et al., 2022).
        """
        raw = self.raw(ps.actor, state)
        action, record = self.codec.sample(self.env, state, raw, key, noise_key)
        logp, _ = self.codec.log_prob(self.env, state, raw, record)
        return action, Sampled(record=record, logp=logp)

    def greedy(self, ps: PPOState, state):
        return self.codec.greedy(self.env, state, self.raw(ps.actor, state))

    def advantages(self, ps: PPOState, traj: Transition):
        """GAE advantages and value targets [T, E] of a time-major trajectory."""
        values = jax.vmap(jax.vmap(lambda s: self.value(ps.critic, s)))
        return gae(
            traj.reward,
            values(traj.state),
            values(traj.next_state),
            traj.terminated,
            traj.ended,
            traj.valid,
            self.gamma,
            self.cfg.gae_lambda,
        )

    def _losses(self, actor, critic, mb: dict):
        env, c = self.env, self.cfg
        w = mb["w"]
        wn = jnp.maximum(w.sum(), 1.0)

        def one(s, rec):
            return self.codec.log_prob(env, s, self.raw(actor, s), rec)

        logp, ent = jax.vmap(one)(mb["state"], mb["record"])  # [B, n]
        ratio = jnp.exp(logp - mb["logp"])
        adv = mb["adv"][:, None]
        surr = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - c.clip_eps, 1.0 + c.clip_eps) * adv)
        per = w[:, None] / (wn * env.n_robots)
        policy_loss = -jnp.sum(per * surr)
        entropy = jnp.sum(per * ent)
        v = jax.vmap(lambda s: self.value(critic, s))(mb["state"])
        value_loss = jnp.sum(w * (v - mb["target"]) ** 2) / wn
        return policy_loss, entropy, value_loss

    def update(self, ps: PPOState, traj: Transition, key: jax.Array):
        """``epochs x minibatches`` clipped-surrogate and value steps on one batch of episodes
        (a time-major :class:`~bicl.rl.transition.Transition` whose ``extra`` is what
        :meth:`sample` returned). Returns the new state and mean losses."""
        c = self.cfg
        adv, target = self.advantages(ps, traj)
        w = traj.valid.astype(jnp.float32)
        if c.normalise_advantages:
            n_act = jnp.maximum(w.sum(), 1.0)
            mean = jnp.sum(w * adv) / n_act
            std = jnp.sqrt(jnp.sum(w * (adv - mean) ** 2) / n_act)
            adv = (adv - mean) / (std + 1e-8)
        data = {
            "state": traj.state,
            "record": traj.extra.record,
            "logp": traj.extra.logp,
            "adv": adv,
            "target": target,
            "w": w,
        }
        size = w.size
        data = jax.tree.map(lambda a: a.reshape((size,) + a.shape[2:]), data)
        mb_size = max(size // c.minibatches, 1)
        n_mb = size // mb_size

        def step(carry, idx):
            st, acc = carry
            mb = jax.tree.map(lambda a: a[idx], data)

            def objective(params):
                # actor and critic share no parameters, so one gradient serves both optimisers
                pl, ent, vl = self._losses(*params, mb)
                return pl - c.ent_coef * ent + vl, (pl, vl, ent)

            grad_fn = jax.value_and_grad(objective, has_aux=True)
            (_, (pl, vl, ent)), (a_grad, c_grad) = grad_fn((st.actor, st.critic))
            a_upd, a_opt = self.actor_tx.update(a_grad, st.actor_opt, st.actor)
            c_upd, c_opt = self.critic_tx.update(c_grad, st.critic_opt, st.critic)
            st = PPOState(
                actor=optax.apply_updates(st.actor, a_upd),
                critic=optax.apply_updates(st.critic, c_upd),
                actor_opt=a_opt,
                critic_opt=c_opt,
            )
            losses = {"policy_loss": pl, "value_loss": vl, "entropy": ent}
            acc = {k: acc[k] + losses[k] for k in acc}
            return (st, acc), None

        def epoch(carry, k):
            perm = jax.random.permutation(k, size)[: n_mb * mb_size].reshape(n_mb, mb_size)
            return jax.lax.scan(step, carry, perm)[0], None

        zeros = {k: jnp.zeros(()) for k in ("policy_loss", "value_loss", "entropy")}
        (ps, acc), _ = jax.lax.scan(epoch, (ps, zeros), jax.random.split(key, c.epochs))
        return ps, {k: v / (c.epochs * n_mb) for k, v in acc.items()}
