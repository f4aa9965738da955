"""Count the replay rows (= learner updates at the default schedule) a Bi-CL training stores,
and how many of them are transitions of live episodes (docs/performance.md).

    python scripts/lockstep_rows.py route/N4_M4 --set comm_neighbours=3 --episodes 6000
"""

from __future__ import annotations

import argparse

import jax

from bicl.algos.base import HParams, TrainConfig, get_algorithm
from bicl.commands.common import add_set_argument, make_env_from_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("env")
    add_set_argument(ap)
    ap.add_argument("--c", type=float, default=10.0)
    ap.add_argument("--episodes", type=int, default=6000)
    ap.add_argument("--report-every", type=int, default=600)
    args = ap.parse_args()
    env = make_env_from_args(args.env, args.sets)
    train = TrainConfig(episodes=args.episodes)
    algo = get_algorithm("bicl")(env, train)
    hp = HParams(c=args.c)
    state = algo.init(jax.random.PRNGKey(0), hp)
    loop = algo._loop(hp)

    @jax.jit
    def iteration(st, key):
        carry = loop.init(st, key)
        carry = jax.lax.while_loop(loop.cond, loop.body, carry)
        return loop.finish(carry)[0], carry.t * train.n_envs, carry.length.sum()

    key = jax.random.PRNGKey(1)
    rows = valid = 0
    for i in range(1, args.episodes // train.n_envs + 1):
        key, k = jax.random.split(key)
        state, r, v = iteration(state, k)
        rows, valid = rows + int(r), valid + int(v)
        if (i * train.n_envs) % args.report_every == 0:
            print(
                f"episodes {i * train.n_envs}: rows {rows} valid {valid} "
                f"fraction {valid / rows:.3f}",
                flush=True,
            )
            rows = valid = 0


if __name__ == "__main__":
    main()
