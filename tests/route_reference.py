"""Independent plain-loop reference of the route utility (`docs/environments.md`), for tests."""

from __future__ import annotations

import numpy as np


def ref_risk(s: float, zone) -> float:
    a, d, b, peak = zone
    if s < a or s > b:
        return 0.0
    if s <= d:
        return peak if d == a else peak * (s - a) / (d - a)
    return peak if b == d else peak * (b - s) / (b - d)


def ref_utility(env, pos, x, y) -> float:
    """U = - sum_i sum_j [prod_k alpha^{k,j}] c_j(s^i) - delta, arrived robots excluded."""
    p = env.params
    length, v_max, beta, delta = float(p.length), float(p.v_max), float(p.beta), float(p.delta)
    zones = np.asarray(p.zones, np.float64)
    n = len(pos)
    arrived = [pos[i] >= length for i in range(n)]
    total = 0.0
    for i in range(n):
        if arrived[i]:
            continue
        for j, zone in enumerate(zones):
            discount = 1.0
            for k in range(n):
                if y[k] == j + 1 and zone[0] <= pos[k] <= zone[2]:  # feasible guard on j
                    speed = 0.0 if arrived[k] else min(abs(x[k]), v_max)
                    discount *= 1.0 - beta * (v_max - speed) / v_max
            total += discount * ref_risk(pos[i], zone)
    return -total - (0.0 if all(arrived) else delta)
