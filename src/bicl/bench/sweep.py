"""``bicl bench sweep``: an R-run sweep (seeds x c, one compiled program) against one run
alone for the same episodes, in one invocation; ``sweep_ratio`` = sweep wall / one-run wall
(R for a sweep that batches nothing), and the walls it projects for the paper's grids.

Both sides run the trainer's own chunk program (``trainer.make_chunk``) with the default
settings; compile time is reported apart and left out of the ratio.
"""

from __future__ import annotations

import jax

from bicl.algos.base import HParams
from bicl.bench.train import timed_training
from bicl.tasks.protocol import Environment

#: the paper's grids: Table I = 4 route presets x 5 c x 3 seeds x 6000 episodes (one sweep per
#: preset); Table II = 8 graph configurations x 15 graphs x 3 methods x 3 seeds x 10000 episodes
TABLE1 = {"sweeps": 4, "runs": 15, "episodes": 6000}
TABLE2 = {"sweeps": 8 * 15 * 3, "runs": 3, "episodes": 10000}


def bench_sweep(
    env: Environment,
    cs: tuple[float, ...] = (0.0, 1.0, 5.0, 10.0, 50.0),
    seeds: int = 3,
    episodes: int = 400,
    eval_every: int = 200,
    seed: int = 0,
) -> dict:
    """Time a ``len(cs) x seeds`` sweep and one run (c = ``cs[-2]`` or the only c) for
    ``episodes`` each; project Table I's and Table II's walls from the per-episode costs."""
    grid = [HParams(c=c) for c in cs for _ in range(seeds)]
    one_c = cs[-2] if len(cs) > 1 else cs[0]
    _, _, one_compile, one_s, _ = timed_training(
        env, [HParams(c=one_c)], episodes, eval_every, seed
    )
    _, _, sweep_compile, sweep_s, metrics = timed_training(env, grid, episodes, eval_every, seed)
    ratio = sweep_s / one_s
    per_run_episode = sweep_s / (len(grid) * episodes)  # seconds per run-episode in a sweep

    def project(grid_spec, runs_per_s_episode):
        return grid_spec["sweeps"] * grid_spec["runs"] * grid_spec["episodes"] * runs_per_s_episode

    return {
        "runs": len(grid),
        "episodes": episodes,
        "devices": len(jax.local_devices()),
        "backend": jax.default_backend(),
        "one_run_s": one_s,
        "one_run_compile_s": one_compile,
        "sweep_s": sweep_s,
        "sweep_compile_s": sweep_compile,
        "sweep_ratio": ratio,
        "run_episodes_per_s": len(grid) * episodes / sweep_s,
        # from this environment's per-run-episode cost in a 15-run sweep; Table II assumes the
        # same cost per run-episode for its (3-seed) graph sweeps: a rough guide, not a run
        "projected_table1_s": project(TABLE1, per_run_episode),
        "projected_table2_s_if_same_cost": project(TABLE2, per_run_episode),
        "final_t_reward_mean": float(metrics["t_reward"].mean()),
    }
