"""Every joint first move of a trained graph run, valued two ways (docs/quality.md).

    python scripts/first_moves.py RUN_DIR [--top 6]

For each run of RUN_DIR (a Bi-CL training on a discrete-move task, whose upper level is QMIX)
and each joint first move from the start state: the learned Q_tot of that move, and the
decentralised return of the team when it takes that move and then follows its own greedy
policy (upper level and imitation guards, as ``bicl eval`` runs it). Where the two rank the
moves differently (Spearman's rho, printed per run), the team's choice at the start is a
value error, not a want of skill in what follows.
"""

from __future__ import annotations

import argparse
import itertools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import spearmanr

from bicl.commands.compare import _load
from bicl.errors import BiclError
from bicl.rl.evaluation import rollout


def first_move_values(algo, st, env):
    """``[(joint move, Q_tot, return)]`` over every joint valid first move from the start."""
    s0 = env.reset(jax.random.PRNGKey(0))
    mask = np.asarray(env.move_mask(s0))
    policy = algo.decentralised_policy(st)

    def forced_return(a):
        def act(s, key):
            x, y = policy(s, key)
            first = s.t == 0
            x = jnp.where(first, a, x)
            return x, jnp.where(first, algo.eta.greedy(st.eta.params, s, x), y)

        return rollout(env, act, jax.random.PRNGKey(0)).ret

    rows = []
    for combo in itertools.product(*(np.flatnonzero(m) for m in mask)):
        a = jnp.asarray(combo, jnp.int32)
        q = float(algo.upper.q_tot(st.upper.params, s0, a))
        rows.append((tuple(int(c) for c in combo), q, float(forced_return(a))))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dir", help="run directory written by bicl train")
    ap.add_argument("--top", type=int, default=6, help="moves listed per run, best return first")
    args = ap.parse_args()
    k = 0
    while True:
        try:
            algo, st, env, label = _load(args.dir, k)
        except BiclError as err:  # past the last run, or not a run directory
            if k == 0:
                raise SystemExit(f"error: {err}") from None
            break
        if not hasattr(algo.upper, "q_tot"):
            raise SystemExit("error: the run's upper level has no Q_tot (not QMIX)")
        rows = first_move_values(algo, st, env)
        rho = spearmanr([r[1] for r in rows], [r[2] for r in rows])[0]
        greedy = max(rows, key=lambda r: r[1])
        print(f"{label}: {len(rows)} joint first moves, Spearman(Q_tot, return) {rho:.2f}")
        print(f"  greedy (argmax Q_tot) {greedy[0]}: Q_tot {greedy[1]:.2f}, return {greedy[2]:.2f}")
        for combo, q, ret in sorted(rows, key=lambda r: -r[2])[: args.top]:
            print(f"  {combo}: Q_tot {q:.2f}, return {ret:.2f}")
        k += 1


if __name__ == "__main__":
    main()
