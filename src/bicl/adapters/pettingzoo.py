"""PettingZoo ``ParallelEnv`` over any bicl environment (interoperability, ``docs/protocol.md``).

``parallel_env(name, **overrides)`` wraps ``bicl.make(name, **overrides)``; the wrapper speaks
only to the environment protocol, so every task works unchanged. Agents are ``robot_0 ..
robot_{n-1}``; per-agent dicts exist only here (bicl itself works on ``[n, ...]`` arrays).

* **Action** of one robot: ``spaces.Dict({"move": ..., "guard": Discrete(Y)})``. ``move`` is
  ``Box(low, high, shape=(1,))`` (a velocity) for continuous-move tasks and ``Discrete(X)`` for
  discrete-move tasks. Guard 0 is "no guard".
* **Observation** of one robot: ``Box(-inf, inf, (obs_dim,), float32)`` (``env.observe``) for
  continuous-move tasks. For discrete-move tasks it is ``Dict({"observation": Box,
  "action_mask": Dict({"move": MultiBinary(X), "guard": MultiBinary(Y)})})``, the layout that
  PettingZoo tools (and ``parallel_api_test``) sample masked actions from.
* **Masks** are also in every ``infos[agent]["action_mask"]``, a dict with the action space's
  keys, so ``action_space(agent).sample(mask=infos[agent]["action_mask"])`` draws a feasible
  action: int8 arrays, and ``None`` for a continuous ``move`` (a ``Box`` takes no mask). The
  guard mask depends on the move (``docs/protocol.md``); before the move is known we give the
  guards feasible for *some* valid move (discrete tasks) or for a zero move (continuous tasks),
  and for discrete tasks the exact table ``infos[agent]["guard_mask_by_move"]`` (int8[X, Y]).
* **Infeasible guards** are treated as **no guard** (the guard is replaced by 0 before the step;
  ``infos[agent]["guard_used"]`` says which guard counted). **Invalid discrete moves** raise
  ``ValueError``: bicl never silently remaps a move.
* **Reward**: the team reward ``U(s, x, y) + goal bonus`` (unshaped, unscaled), the same float to
  every agent. All agents terminate together when the whole team has arrived and are truncated
  together at ``env.max_steps``; robots that arrive early stay in ``agents`` (they may still
  guard).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from bicl.tasks.protocol import ContinuousMoves, Environment, step
from bicl.tasks.registry import make


@jax.jit
def _reset(env: Environment, key: jax.Array):
    state = env.reset(key)
    return state, env.observe(state)


@jax.jit
def _step(env: Environment, state, x: jax.Array, y: jax.Array):
    feasible = jnp.take_along_axis(env.guard_mask(state, x), y[:, None], axis=1)[:, 0]
    y = jnp.where(feasible, y, 0)
    out = step(env, state, x, y)
    return out, env.observe(out.next_state), y


@jax.jit
def _masks(env: Environment, state):
    """(move mask [n, X] or None, guard mask [n, Y], guard mask by move [n, X, Y] or None)."""
    n = env.n_robots
    if isinstance(env.move_space, ContinuousMoves):
        return None, env.guard_mask(state, jnp.zeros((n,), jnp.float32)), None
    move = env.move_mask(state)
    moves = jnp.arange(env.move_space.n, dtype=jnp.int32)
    by_move = jax.vmap(lambda m: env.guard_mask(state, jnp.full((n,), m)), out_axes=1)(moves)
    by_move = by_move & move[:, :, None]
    return move, jnp.any(by_move, axis=1) | (jnp.arange(env.n_guards) == 0), by_move


class BiclParallelEnv(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over a bicl :class:`~bicl.tasks.protocol.Environment`."""

    metadata = {"name": "bicl_parallel_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, env: Environment, name: str = "bicl"):
        self.env = env
        self.name = name
        self.render_mode = None
        self.possible_agents = [f"robot_{i}" for i in range(env.n_robots)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._continuous = isinstance(env.move_space, ContinuousMoves)
        self._rng = np.random.default_rng()
        self._state = None
        # one space object per agent, returned by every call (PettingZoo requires identity)
        pairs = {a: self._make_spaces() for a in self.possible_agents}
        self._observation_spaces = {a: o for a, (o, _) in pairs.items()}
        self._action_spaces = {a: act for a, (_, act) in pairs.items()}

    def observation_space(self, agent: str) -> spaces.Space:
        """The agent's observation space (the same object on every call)."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """The agent's action space (the same object on every call)."""
        return self._action_spaces[agent]

    def _make_spaces(self) -> tuple[spaces.Space, spaces.Space]:
        env = self.env
        box = spaces.Box(-np.inf, np.inf, (env.obs_dim,), np.float32)
        if self._continuous:
            space = env.move_space
            move = spaces.Box(float(space.low), float(space.high), (1,), np.float32)
            obs = box
        else:
            move = spaces.Discrete(env.move_space.n)
            n_moves, n_guards = env.move_space.n, env.n_guards
            mask = spaces.Dict(
                {"move": spaces.MultiBinary(n_moves), "guard": spaces.MultiBinary(n_guards)}
            )
            obs = spaces.Dict({"observation": box, "action_mask": mask})
        return obs, spaces.Dict({"move": move, "guard": spaces.Discrete(env.n_guards)})

    def _observations(self, obs: jax.Array, masks) -> tuple[dict, dict]:
        obs = np.asarray(obs, np.float32)
        move, guard, by_move = (None if m is None else np.asarray(m, np.int8) for m in masks)
        observations, infos = {}, {}
        for agent in self.agents:
            i = self._index[agent]
            if self._continuous:
                # a Box takes no mask: None, so that Dict.sample(mask=...) sees every key
                info_mask = {"move": None, "guard": guard[i]}
                observations[agent] = obs[i]
            else:
                info_mask = {"move": move[i], "guard": guard[i]}
                observations[agent] = {"observation": obs[i], "action_mask": dict(info_mask)}
            infos[agent] = {"action_mask": info_mask}
            if by_move is not None:
                infos[agent]["guard_mask_by_move"] = by_move[i]
        return observations, infos

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``seed`` makes it (and later resets without a seed) reproducible."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        key = jax.random.PRNGKey(int(self._rng.integers(0, 2**31 - 1)))
        self._state, obs = _reset(self.env, key)
        self.agents = list(self.possible_agents)
        return self._observations(obs, _masks(self.env, self._state))

    def _actions(self, actions: dict[str, Any]) -> tuple[jax.Array, jax.Array]:
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {', '.join(missing)}")
        n = self.env.n_robots
        x = np.zeros(n, np.float32 if self._continuous else np.int32)
        y = np.zeros(n, np.int32)
        for agent in self.agents:
            i = self._index[agent]
            act = actions[agent]
            x[i] = np.asarray(act["move"]).reshape(-1)[0]
            y[i] = int(act["guard"])
            if not 0 <= y[i] < self.env.n_guards:
                raise ValueError(f"{agent}: guard {y[i]} outside [0, {self.env.n_guards})")
        if not self._continuous:
            valid = np.asarray(self.env.move_mask(self._state))
            for agent in self.agents:
                i = self._index[agent]
                if not (0 <= x[i] < valid.shape[1] and valid[i, x[i]]):
                    raise ValueError(f"{agent}: move {x[i]} is not valid now (see action_mask)")
        return jnp.asarray(x), jnp.asarray(y)

    def step(self, actions: dict[str, Any]):
        """One team step; see the module docstring for rewards, masks and infeasible guards."""
        if not self.agents:
            raise RuntimeError("step() after the episode ended; call reset()")
        x, y = self._actions(actions)
        out, obs, used = _step(self.env, self._state, x, y)
        self._state = out.next_state
        observations, infos = self._observations(obs, _masks(self.env, self._state))
        reward = float(out.reward)
        term, trunc = bool(out.terminated), bool(out.truncated)
        used = np.asarray(used)
        agents = self.agents
        rewards = {a: reward for a in agents}
        terminations = {a: term for a in agents}
        truncations = {a: trunc for a in agents}
        for a in agents:
            infos[a]["guard_used"] = int(used[self._index[a]])
            infos[a]["utility"] = float(out.utility)
        if term or trunc:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state vector (``env.state_vector``)."""
        return np.asarray(self.env.state_vector(self._state), np.float32)

    def render(self):
        """No rendering: the adapter has no render modes (see ``bicl render``)."""
        return None

    def close(self):
        """Nothing to release."""


def parallel_env(name: str, **overrides: Any) -> BiclParallelEnv:
    """A PettingZoo ``ParallelEnv`` over ``bicl.make(name, **overrides)``."""

    return BiclParallelEnv(make(name, **overrides), name=name)
