"""Imitation level of Bi-CL (paper eq. (7b)): local guard policies ``eta^i(o^i, x^{N_i})``.

Each robot has its own network; its logits are masked by the robot's feasible guards (a local
quantity), so ``eta`` never proposes an infeasible guard. Trained on the optimiser's ``y*``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from bicl.rl.features import guard_inputs, move_feature_dim
from bicl.rl.networks import MLP, PerRobot, masked_logits
from bicl.tasks.protocol import Environment


@struct.dataclass
class ImitationConfig:
    """Hyper-parameters of the imitation policies."""

    hidden: tuple[int, ...] = struct.field(pytree_node=False, default=(64, 64))
    lr: float = struct.field(pytree_node=False, default=1e-3)
    # "cross_entropy" (default) or "quadratic": the paper's E||e(y*) - e(yhat)||^2 = 2 (1 - p(y*)).
    # Both are minimised by p(y*) = 1; cross-entropy has useful gradients when p(y*) is small.
    loss: str = struct.field(pytree_node=False, default="cross_entropy")


@struct.dataclass
class ImitationState:
    params: dict
    opt: optax.OptState


class Imitation:
    """The ``eta`` networks of all robots: features, probabilities, greedy guards, updates."""

    def __init__(self, env: Environment, cfg: ImitationConfig):
        if cfg.loss not in ("cross_entropy", "quadratic"):
            raise ValueError(f"unknown imitation loss {cfg.loss!r}")
        self.env, self.cfg = env, cfg
        self.net = PerRobot(MLP(cfg.hidden, env.n_guards, out_scale=0.1), env.n_robots)
        self.opt = optax.flatten(optax.adam(cfg.lr))  # one fused update (fewer XLA ops)
        self.in_dim = env.obs_dim + (env.n_robots + 1) * move_feature_dim(env)

    def init(self, key: jax.Array) -> ImitationState:
        params = self.net.init(key, jnp.zeros((self.env.n_robots, self.in_dim)))
        return ImitationState(params=params, opt=self.opt.init(params))

    def inputs(self, state, x: jax.Array) -> jax.Array:
        """float[n, in_dim]: local observation plus own and neighbours' moves."""
        return guard_inputs(self.env, state, x)

    def logits(self, params, state, x: jax.Array) -> jax.Array:
        raw = self.net.apply(params, self.inputs(state, x))
        return masked_logits(raw, self.env.guard_mask(state, x))

    def probs(self, params, state, x: jax.Array) -> jax.Array:
        """float[n, Y]: ``p_eta^i`` over guard options (0 on infeasible ones)."""
        return jax.nn.softmax(self.logits(params, state, x), axis=-1)

    def greedy(self, params, state, x: jax.Array) -> jax.Array:
        """int32[n]: the decentralised guard choice ``argmax eta^i``."""
        return jnp.argmax(self.logits(params, state, x), axis=-1).astype(jnp.int32)

    def loss(self, params, states, x, y_star, valid) -> jax.Array:
        """Imitation loss on a batch of (state, x, y*) with validity weights."""
        # env features state by state, then every robot's net once over the batch
        inputs, mask = jax.vmap(lambda s, a: (self.inputs(s, a), self.env.guard_mask(s, a)))(
            states, x
        )
        logits = masked_logits(self.net.apply(params, inputs), mask)  # [B, n, Y]
        logp = jax.nn.log_softmax(logits, axis=-1)
        logp_star = jnp.take_along_axis(logp, y_star[..., None], axis=-1)[..., 0]  # [B, n]
        if self.cfg.loss == "quadratic":
            per = 2.0 * (1.0 - jnp.exp(logp_star))
        else:
            per = -logp_star
        w = valid[:, None].astype(jnp.float32)
        return jnp.sum(per * w) / jnp.maximum(jnp.sum(w) * self.env.n_robots, 1.0)

    def update(self, st: ImitationState, states, x, y_star, valid):
        """One gradient step; returns the new state and the loss."""
        loss, grads = jax.value_and_grad(self.loss)(st.params, states, x, y_star, valid)
        upd, opt = self.opt.update(grads, st.opt, st.params)
        return ImitationState(params=optax.apply_updates(st.params, upd), opt=opt), loss
