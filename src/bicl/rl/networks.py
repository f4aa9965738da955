"""Networks shared by every algorithm: MLPs, per-robot (independent) stacks, the QMIX mixer.

Per-robot policies are *independent* networks, as in the paper: their parameters are stacked on a
leading ``[n_robots]`` axis and applied with ``vmap`` (one network per robot, no weight sharing).
:class:`Shared` is the same interface over one network every robot runs on its own inputs
(parameter sharing; still decentralised execution).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp


class MLP(nn.Module):
    """Plain MLP with ReLU hidden layers and a linear output."""

    hidden: Sequence[int]
    out: int
    out_scale: float = 1.0  # scale of the last layer's init (small for policy heads)
    layer_norm: bool = False  # LayerNorm before each hidden ReLU

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.Dense(width)(x)
            x = nn.relu(nn.LayerNorm()(x) if self.layer_norm else x)
        init = nn.initializers.variance_scaling(self.out_scale, "fan_avg", "uniform")
        return nn.Dense(self.out, kernel_init=init)(x)


class PerRobot:
    """``n`` independent copies of a module: params stacked on axis 0, inputs ``[n, ...]``."""

    def __init__(self, module: nn.Module, n: int):
        self.module, self.n = module, n

    def init(self, key: jax.Array, sample_input: jax.Array):
        """Independent initialisations for each robot; ``sample_input`` is ``[n, d]``."""
        keys = jax.random.split(key, self.n)
        return jax.vmap(self.module.init)(keys, sample_input)

    def apply(self, params, inputs: jax.Array) -> jax.Array:
        """``inputs`` [..., n, d] -> outputs [..., n, out] (robot i uses params[i]).

        With leading batch axes (a sampled batch of states) the robot axis goes first, so each
        layer is one matmul per robot over the whole batch, ``[n, B, d] @ [n, d, h]``: the same
        products as applying the nets state by state (bitwise equal on XLA CPU, tested), with
        far fewer and larger operations (``docs/performance.md``).
        """
        if inputs.ndim == 2:
            return jax.vmap(self.module.apply)(params, inputs)
        lead, d = inputs.shape[:-2], inputs.shape[-1]
        x = jnp.moveaxis(inputs.reshape(-1, self.n, d), 1, 0)  # [n, B, d]
        y = jax.vmap(self.module.apply)(params, x)  # [n, B, out]
        return jnp.moveaxis(y, 0, 1).reshape(*lead, self.n, y.shape[-1])


class Shared:
    """One copy of a module that every robot applies to its own inputs (parameter sharing),
    with :class:`PerRobot`'s interface: inputs ``[..., n, d]`` -> outputs ``[..., n, out]``.
    Each robot's input tells it apart (its own position, the mask of whom it sees)."""

    def __init__(self, module: nn.Module, n: int):
        self.module, self.n = module, n

    def init(self, key: jax.Array, sample_input: jax.Array):
        """One initialisation; ``sample_input`` is ``[n, d]``."""
        return self.module.init(key, sample_input[0])

    def apply(self, params, inputs: jax.Array) -> jax.Array:
        return self.module.apply(params, inputs)


class QMixer(nn.Module):
    """QMIX monotonic mixer: ``Q_tot = w2 . elu(w1^T q + b1) + b2`` with ``w >= 0`` from
    hypernetworks over the global state (Rashid et al., 2018)."""

    n_agents: int
    embed: int = 32
    # hypernetworks read a LayerNorm-ed ReLU embedding of the state instead of the raw state
    layer_norm: bool = False

    @nn.compact
    def __call__(self, q: jax.Array, state: jax.Array) -> jax.Array:
        if self.layer_norm:
            state = nn.relu(nn.LayerNorm()(nn.Dense(self.embed)(state)))
        w1 = jnp.abs(nn.Dense(self.n_agents * self.embed)(state)).reshape(self.n_agents, self.embed)
        b1 = nn.Dense(self.embed)(state)
        w2 = jnp.abs(MLP((self.embed,), self.embed)(state))
        b2 = MLP((self.embed,), 1)(state)[0]
        hidden = nn.elu(q @ w1 + b1)
        return hidden @ w2 + b2


def masked_logits(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Logits with invalid options at a large negative value (probability exactly 0)."""
    return jnp.where(mask, logits, -1e9)


def lr_factor(episode, lr_end: float, decay_episodes: int) -> jax.Array | None:
    """Learning-rate multiplier of a training episode: 1 at episode 0, falling linearly to
    ``lr_end`` at ``decay_episodes`` and staying there; None (constant rates) when
    ``lr_end == 1``. A fixed episode count rather than the run's budget, so that a run resumed
    to a larger budget matches one trained straight to it (as the exploration noise decays)."""
    if lr_end == 1.0:
        return None
    if episode is None:
        raise ValueError("a decaying learning rate (lr_end != 1) needs the episode")
    frac = jnp.clip(jnp.asarray(episode, jnp.float32) / max(decay_episodes, 1), 0.0, 1.0)
    return 1.0 + frac * (lr_end - 1.0)


def scale_updates(updates, factor):
    """Optimizer updates times ``factor`` (None: unchanged). For Adam this is exactly the
    learning rate times ``factor``: its moment estimates do not depend on the learning rate."""
    if factor is None:
        return updates
    return jax.tree.map(lambda u: u * factor, updates)


def soft_update(target, online, tau: float):
    """Polyak averaging ``target <- (1 - tau) target + tau online``."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)
