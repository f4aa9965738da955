"""A user-written bicl task in one file: robots cross a corridor of hazardous cells.

Robots start in cell 0 and must reach the last cell. Each step a robot either stays or advances
one cell (the *move*); a robot that stays may raise a shield (the *guard*) that halves the hazard
of every other robot in its cell. Everything else (Bi-CL, the exact solver, evaluation, the
PettingZoo adapter) works on it unchanged, because it implements the environment protocol.

    python examples/shield_corridor.py        # trains Bi-CL on it for a few hundred episodes
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from bicl import DiscreteMoves, Environment


@struct.dataclass
class CorridorState:
    cell: jax.Array  # int32[n]
    t: jax.Array


class ShieldCorridor(Environment):
    """n robots, hazard per cell, move 0 = stay / 1 = advance, guard 0 = none / 1 = shield."""

    hazard: jax.Array  # float[C]
    n: int = struct.field(pytree_node=False, default=3)
    horizon: int = struct.field(pytree_node=False, default=20)

    n_robots = property(lambda self: self.n)
    n_guards = property(lambda self: 2)
    move_space = property(lambda self: DiscreteMoves(n=2))
    max_steps = property(lambda self: self.horizon)
    obs_dim = property(lambda self: 2 + self.n)
    state_dim = property(lambda self: self.n + 1)

    @property
    def goal(self) -> int:
        return self.hazard.shape[0] - 1

    def reset(self, key):
        return CorridorState(cell=jnp.zeros(self.n, jnp.int32), t=jnp.zeros((), jnp.int32))

    def arrived(self, state):
        return state.cell >= self.goal

    def move_mask(self, state):
        # arrived robots may only stay
        return jnp.stack([jnp.ones(self.n, bool), ~self.arrived(state)], axis=1)

    def transition(self, state, x):
        step = jnp.where(self.arrived(state), 0, jnp.clip(x, 0, 1))
        return CorridorState(cell=state.cell + step, t=state.t + 1)

    def guard_mask(self, state, x):
        can_shield = (x == 0) & (self.hazard[state.cell] > 0)  # only while staying
        return jnp.stack([jnp.ones(self.n, bool), can_shield], axis=1)

    def utility(self, state, x, y):
        shield = (y == 1) & self.guard_mask(state, x)[:, 1]
        same = state.cell[:, None] == state.cell[None, :]
        others = same & ~jnp.eye(self.n, dtype=bool) & shield[None, :]
        factor = 0.5 ** others.sum(axis=1)
        cost = jnp.where(self.arrived(state), 0.0, self.hazard[state.cell] * factor)
        return -cost.sum() - 1.0 * ~jnp.all(self.arrived(state))

    def truncated(self, state):
        return state.t >= self.horizon

    def goal_bonus(self, state, next_state):
        return 5.0 * (self.done(next_state) & ~self.done(state))

    def neighbours(self, state):  # everyone sees robots within one cell
        near = jnp.abs(state.cell[:, None] - state.cell[None, :]) <= 1
        return near & ~jnp.eye(self.n, dtype=bool)

    def observe(self, state):
        rel = state.cell / self.goal
        seen = jnp.where(self.neighbours(state), rel[None, :], 0.0)
        return jnp.concatenate(
            [rel[:, None], self.arrived(state)[:, None].astype(jnp.float32), seen], axis=1
        )

    def state_vector(self, state):
        return jnp.concatenate([state.cell / self.goal, (state.t / self.horizon)[None]])


def make_corridor(n: int = 3) -> ShieldCorridor:
    """A corridor of 8 cells with two hazardous stretches."""
    hazard = jnp.array([0, 1, 1.5, 0, 0, 1.5, 1, 0], jnp.float32)
    return ShieldCorridor(hazard=hazard, n=n, horizon=30)


if __name__ == "__main__":
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL
    from bicl.rl.trainer import init_runs, make_chunk, stack_hparams

    env = make_corridor()
    algo = BiCL(env, TrainConfig(n_envs=8, eval_every=80, warmup=256))
    hps = stack_hparams([HParams(c=1.0)])
    runs = init_runs(algo, jax.random.split(jax.random.PRNGKey(0), 1), hps)
    chunk = make_chunk(algo, 10)
    for _ in range(5):
        runs, m = chunk(runs, hps)
        print(f"episode {int(m['episode'][0])}: T-Reward {float(m['t_reward'][0]):.2f}")
