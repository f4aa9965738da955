"""Full-action codecs: the baselines' action spaces ``move x guard`` for the shared learners.

Bi-CL's upper levels act in the reduced space (moves only: :class:`~bicl.learners.ddpg.
VelocityCodec`, :class:`~bicl.learners.qmix.MoveCodec`). The baselines use the *same* learners
with the codecs here, which add the guard to the action:

* :class:`GumbelGuardCodec` (``DDPGCodec``, MADDPG): velocity + a Gumbel-softmax guard over the
  feasible guards;
* :class:`ProductCodec` (``QMIXCodec``, QMIX; also MAPPO's graph policy): a discrete product
  ``move option x guard`` with the joint feasibility mask;
* :class:`GaussianGuardPolicy` and :class:`CategoricalPolicy` (``PPOCodec``, MAPPO): stochastic
  policies over the same actions (Gaussian velocity then masked guard; masked categorical over
  any ``QMIXCodec``'s options, e.g. :class:`ProductCodec`).

All read guard feasibility from the protocol's ``guard_mask(state, x)``, evaluated at the move
the robot actually takes, so an infeasible guard is never executed.
"""

from __future__ import annotations

import copy

import distrax
import jax
import jax.numpy as jnp

from bicl.learners.ddpg import VelocityCodec
from bicl.learners.qmix import velocity_levels
from bicl.rl.networks import masked_logits
from bicl.tasks.protocol import ContinuousMoves, Environment


class GumbelGuardCodec:
    """MADDPG's full action: velocity (as :class:`VelocityCodec`) + a Gumbel-softmax guard.

    The actor's raw output per robot is ``[velocity pre-activation, guard logits (Y)]``. Guard
    logits are masked by ``guard_mask(s, x)`` at the robot's velocity. Critic features per robot
    are ``[x / v_max, guard encoding (Y)]``:

    * ``features`` (actor update and target actions): with ``straight_through`` a hard one-hot
      Gumbel sample whose gradient is that of the relaxed softmax (Jang et al., 2017), else the
      relaxed probabilities ``softmax((logits + g) / temperature)``;
    * ``explore``: a hard Gumbel-max sample (an exact draw from the masked softmax), so the
      stored features are the one-hot of the executed guard;
    * ``greedy``: ``argmax`` of the masked logits.
    """

    def __init__(
        self,
        env: Environment,
        temperature: float = 1.0,
        straight_through: bool = True,
        velocity_margin: float = 0.0,
        stop_band: float = 0.0,
    ):
        if temperature <= 0:
            raise ValueError(f"gumbel temperature must be > 0, got {temperature}")
        self.velocity = VelocityCodec(env, velocity_margin, stop_band)
        self.n_guards = env.n_guards
        self.temperature, self.straight_through = temperature, straight_through
        self.raw_dim = self.velocity.raw_dim + env.n_guards
        self.feature_dim = self.velocity.feature_dim + env.n_guards
        self.velocity_dim = self.velocity.feature_dim

    def widened(self, frac: jax.Array) -> GumbelGuardCodec:
        """This codec with ``frac`` of its velocity's stop band in force
        (:meth:`~bicl.learners.ddpg.VelocityCodec.widened`)."""
        new = copy.copy(self)
        new.velocity = self.velocity.widened(frac)
        return new

    def _split(self, raw):
        d = self.velocity.raw_dim
        return raw[:, :d], raw[:, d:]

    def _guard_logits(self, env, state, x, logits):
        return masked_logits(logits, env.guard_mask(state, x))

    def features(self, env, state, raw, key):
        k_v, k_g = jax.random.split(key)
        raw_v, raw_g = self._split(raw)
        u = self.velocity.features(env, state, raw_v, k_v)  # x / v_max
        logits = self._guard_logits(env, state, self.velocity.v_max * u[:, 0], raw_g)
        g = jax.random.gumbel(k_g, logits.shape)
        soft = jax.nn.softmax((logits + g) / self.temperature, axis=-1)
        if self.straight_through:
            hard = jax.nn.one_hot(jnp.argmax(soft, axis=-1), self.n_guards, dtype=soft.dtype)
            soft = soft + jax.lax.stop_gradient(hard - soft)
        return jnp.concatenate([u, soft], axis=1)

    def explore(self, env, state, raw, key, noise, uniform):
        k_v, k_g = jax.random.split(key)
        raw_v, raw_g = self._split(raw)
        (x, _), u = self.velocity.explore(env, state, raw_v, k_v, noise, uniform)
        logits = self._guard_logits(env, state, x, raw_g)
        y = jnp.argmax(logits + jax.random.gumbel(k_g, logits.shape), axis=-1).astype(jnp.int32)
        onehot = jax.nn.one_hot(y, self.n_guards, dtype=jnp.float32)
        return (x, y), jnp.concatenate([u, onehot], axis=1)

    def greedy(self, env, state, raw):
        raw_v, raw_g = self._split(raw)
        x, _ = self.velocity.greedy(env, state, raw_v)
        y = jnp.argmax(self._guard_logits(env, state, x, raw_g), axis=-1).astype(jnp.int32)
        return x, y


class ProductCodec:
    """Discrete full action ``a = k * Y + g``: move option ``k`` x guard ``g`` (Y guard options).

    Move options: discrete-move tasks use their moves (``k`` = the move, masked by
    ``move_mask``); continuous-move tasks use ``levels`` velocities evenly spaced over
    ``[low, high]`` (default 7; with ``v_max = 3`` these are the integer speeds -3..3, the ones
    the exact optimum of :mod:`bicl.analysis.optimum` uses), all valid.

    Assumption (holds for the route and graph tasks): robot ``i``'s guard feasibility depends on
    the state and its *own* move ``x^i`` only, so the mask of option ``(k, g)`` is
    ``guard_mask(s, full(n, move_k))[i, g]``, evaluated once per move option (a vmap over
    ``k``), AND the move's validity.
    """

    def __init__(self, env: Environment, levels: int = 7):
        space = env.move_space
        self.continuous = isinstance(space, ContinuousMoves)
        if self.continuous:
            self.moves = velocity_levels(space, levels)
        else:
            self.moves = jnp.arange(space.n, dtype=jnp.int32)
        self.n_moves = int(self.moves.shape[0])
        self.n_guards = env.n_guards
        self.n_options = self.n_moves * self.n_guards

    def move_mask(self, env, state) -> jax.Array:
        """bool[n, K]: valid move options."""
        if self.continuous:
            return jnp.ones((env.n_robots, self.n_moves), bool)
        return env.move_mask(state)

    def joint_mask(self, env, state) -> jax.Array:
        """bool[n, K, Y]: move option valid and guard feasible after that move."""
        n = env.n_robots
        guards = jax.vmap(lambda m: env.guard_mask(state, jnp.full((n,), m)))(self.moves)
        return self.move_mask(env, state)[:, :, None] & jnp.transpose(guards, (1, 0, 2))

    def mask(self, env, state):
        return self.joint_mask(env, state).reshape(env.n_robots, self.n_options)

    def decode(self, env, state, a):
        return self.moves[a // self.n_guards], (a % self.n_guards).astype(jnp.int32)


class GaussianGuardPolicy:
    """MAPPO's route policy: velocity ``u ~ N(mu, sigma)`` (in units of ``v_max``), executed as
    ``x = v_max clip(u, -1, 1)``, then guard ``y ~ Cat(logits masked by guard_mask(s, x))``.

    Raw output per robot: ``[pre-mean, guard logits (Y), log sigma]`` (the last column is the
    learner's state-independent log-std parameter, ``n_std = 1``); ``mu = tanh(pre-mean)``
    stays inside the clip range, so the policy cannot push its mean far past a bound where
    every sample executes the same velocity and the gradient (and exploration) vanishes. The
    record kept for the PPO ratio is the unclipped ``u`` and ``y``: the likelihood of what was
    sampled, clipping being part of the environment's response.
    """

    n_std = 1

    def __init__(self, env: Environment):
        space = env.move_space
        if not isinstance(space, ContinuousMoves):
            raise TypeError("GaussianGuardPolicy needs a task with continuous moves")
        self.v_max = space.high
        self.n_guards = env.n_guards
        self.raw_dim = 1 + env.n_guards

    def _velocity(self, raw) -> distrax.Normal:
        return distrax.Normal(jnp.tanh(raw[:, 0]), jnp.exp(raw[:, -1]))

    def _guard(self, env, state, raw, x) -> distrax.Categorical:
        logits = masked_logits(raw[:, 1 : 1 + self.n_guards], env.guard_mask(state, x))
        return distrax.Categorical(logits=logits)

    def _move(self, u):
        return self.v_max * jnp.clip(u, -1.0, 1.0)

    def sample(self, env, state, raw, key, noise_key=None):
        """With ``noise_key`` the velocity noise ``u - mu`` is ``sigma * N(0, 1)`` drawn from it
        (shared over the steps that share the key: correlated exploration); the guard is
        always drawn from ``key``."""
        k_v, k_g = jax.random.split(key)
        vel = self._velocity(raw)
        if noise_key is None:
            u = vel.sample(seed=k_v)
        else:
            u = vel.loc + vel.scale * jax.random.normal(noise_key, vel.loc.shape)
        x = self._move(u)
        y = self._guard(env, state, raw, x).sample(seed=k_g).astype(jnp.int32)
        return (x, y), {"u": u, "y": y}

    def log_prob(self, env, state, raw, record):
        vel = self._velocity(raw)
        guard = self._guard(env, state, raw, self._move(record["u"]))
        logp = vel.log_prob(record["u"]) + guard.log_prob(record["y"])
        return logp, vel.entropy() + guard.entropy()

    def greedy(self, env, state, raw):
        x = self._move(jnp.tanh(raw[:, 0]))
        return x, self._guard(env, state, raw, x).mode().astype(jnp.int32)


class CategoricalPolicy:
    """MAPPO's discrete policy: a masked categorical over a ``QMIXCodec``'s options (the graph
    task uses :class:`ProductCodec`, i.e. move x guard with the joint mask)."""

    n_std = 0

    def __init__(self, options):
        self.options = options
        self.raw_dim = options.n_options

    def _dist(self, env, state, raw) -> distrax.Categorical:
        return distrax.Categorical(logits=masked_logits(raw, self.options.mask(env, state)))

    def sample(self, env, state, raw, key, noise_key=None):
        del noise_key  # no continuous noise to correlate
        a = self._dist(env, state, raw).sample(seed=key).astype(jnp.int32)
        return self.options.decode(env, state, a), {"a": a}

    def log_prob(self, env, state, raw, record):
        dist = self._dist(env, state, raw)
        return dist.log_prob(record["a"]), dist.entropy()

    def greedy(self, env, state, raw):
        a = self._dist(env, state, raw).mode().astype(jnp.int32)
        return self.options.decode(env, state, a)
