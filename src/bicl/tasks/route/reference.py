"""The route task as a plain Python/NumPy Gymnasium env: the route task's NumpyReference, the
reference side of ``bicl bench env`` (``bicl.analysis.throughput``)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from bicl.tasks.route.env import RouteEnv


class NumpyRouteEnv(gym.Env):
    """Reference route task (`docs/environments.md`) in plain Python: one env, loops over robots.

    Same semantics as :class:`bicl.tasks.route.env.RouteEnv`: risk at the position before the move,
    arrived robots stay, accrue nothing and guard at speed 0, ``delta`` while anyone is on the
    way, the goal bonus once. The action is ``(velocities[n], guards[n])``.
    """

    def __init__(self, env: RouteEnv, seed: int = 0):
        p = env.params
        self.n = p.n_robots
        self.length = float(p.length)
        self.v_max = float(p.v_max)
        self.beta = float(p.beta)
        self.delta = float(p.delta)
        self.bonus = float(p.goal_bonus)
        self.spread = float(p.start_spread)
        self.radius = float(p.sensing_radius)
        self.graph = None if p.comm_graph is None else np.asarray(p.comm_graph).tolist()
        self.max_steps = p.max_steps
        self.zones = [tuple(float(v) for v in z) for z in np.asarray(p.zones)]
        m = len(self.zones)
        self.zone_features = bool(p.zone_features)
        width = 2 + 2 * self.n + (2 * m if self.zone_features else 0)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.n, width), np.float32)
        self.action_space = gym.spaces.Tuple(
            (
                gym.spaces.Box(-self.v_max, self.v_max, (self.n,)),
                gym.spaces.MultiDiscrete([m + 1] * self.n),
            )
        )
        self.rng = np.random.default_rng(seed)
        self.pos = [0.0] * self.n
        self.t = 0

    @staticmethod
    def risk(s: float, zone: tuple[float, float, float, float]) -> float:
        """Triangular risk of one zone at position ``s``."""
        a, d, b, peak = zone
        if s < a or s > b:
            return 0.0
        if s <= d:
            return peak if d <= a else peak * (s - a) / (d - a)
        return peak if b <= d else peak * (b - s) / (b - d)

    def random_action(self, rng: np.random.Generator) -> tuple[list[float], list[int]]:
        """Velocities uniform in ``[-v_max, v_max]``, guards uniform over all ``m + 1`` options."""
        v = rng.uniform(-self.v_max, self.v_max, self.n).tolist()
        return v, rng.integers(0, len(self.zones) + 1, self.n).tolist()

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.pos = [min(self.rng.uniform() * self.spread, self.length) for _ in range(self.n)]
        self.t = 0
        return self._observe(), {}

    def _observe(self) -> np.ndarray:
        obs = []
        for i in range(self.n):
            row = [self.pos[i] / self.length, 1.0 if self.pos[i] >= self.length else 0.0]
            seen, mask = [], []
            for j in range(self.n):
                if self.graph is not None:
                    sees = i != j and bool(self.graph[i][j])
                else:
                    sees = i != j and abs(self.pos[i] - self.pos[j]) <= self.radius
                seen.append(self.pos[j] / self.length if sees else 0.0)
                mask.append(1.0 if sees else 0.0)
            zones = []
            if self.zone_features:  # inside flags, then risk / peak; 0 once arrived
                on = self.pos[i] < self.length
                inside = [1.0 if on and a <= self.pos[i] <= b else 0.0 for a, _, b, _ in self.zones]
                risk = [
                    self.risk(self.pos[i], z) / (z[3] if z[3] > 0 else 1.0) if on else 0.0
                    for z in self.zones
                ]
                zones = inside + risk
            obs.append(row + seen + mask + zones)
        return np.asarray(obs, np.float32)  # what the Box observation space holds

    def step(self, action):
        velocities, guards = action
        arrived = [s >= self.length for s in self.pos]
        cost = 0.0
        for j, zone in enumerate(self.zones):
            a, _, b, _ = zone
            discount = 1.0
            for k in range(self.n):
                if guards[k] == j + 1 and a <= self.pos[k] <= b:
                    speed = 0.0 if arrived[k] else min(abs(velocities[k]), self.v_max)
                    discount *= 1.0 - self.beta * (self.v_max - speed) / self.v_max
            for i in range(self.n):
                if not arrived[i]:
                    cost += discount * self.risk(self.pos[i], zone)
        reward = -cost - (0.0 if all(arrived) else self.delta)
        for i in range(self.n):
            if not arrived[i]:
                v = max(-self.v_max, min(self.v_max, velocities[i]))
                self.pos[i] = max(0.0, min(self.length, self.pos[i] + v))
        self.t += 1
        terminated = all(s >= self.length for s in self.pos)
        if terminated and not all(arrived):
            reward += self.bonus
        truncated = self.t >= self.max_steps and not terminated
        return self._observe(), reward, terminated, truncated, {}
