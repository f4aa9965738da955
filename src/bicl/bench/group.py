"""``bicl bench group``: the frozen graphs of one configuration trained in one program (the
graphs as data, padded to common shapes) against one program per graph, in one invocation.

Both sides train Bi-CL with the default settings for the same episodes and seeds through the
trainer's chunk program; each side's compile time is reported with its training time, since
saving compiles is what a group is for on a CPU (``docs/performance.md``).
"""

from __future__ import annotations

import time

from bicl.algos.base import HParams
from bicl.bench.train import timed_training
from bicl.rl.trainer import stack_envs
from bicl.tasks.protocol import padded_to
from bicl.tasks.registry import make


def bench_group(
    config: str, graphs: int = 15, seeds: int = 1, episodes: int = 200, eval_every: int = 200
) -> dict:
    """Time ``graphs`` frozen graphs of ``graph/<config>`` x ``seeds`` (c = 10) in one program
    and the same runs one program per graph; ``group_ratio`` = group wall / per-graph wall,
    both compile included."""
    envs = [make(f"graph/{config}/{i}") for i in range(graphs)]
    hp = HParams(c=10.0)
    t0 = time.perf_counter()
    stacked = stack_envs([e for e in envs for _ in range(seeds)])
    template = padded_to(envs[0], envs)
    # every graph's runs get the seeds it gets alone
    _, _, g_compile, g_train, g_metrics = timed_training(
        template, [hp] * (graphs * seeds), episodes, eval_every, envs=stacked, repeat_keys=graphs
    )
    group_s = time.perf_counter() - t0
    separate_compile = separate_train = 0.0
    separate = []
    for env in envs:
        _, _, c_s, t_s, m = timed_training(env, [hp] * seeds, episodes, eval_every)
        separate_compile += c_s
        separate_train += t_s
        separate.append(m["t_reward"])
    separate_s = separate_compile + separate_train
    return {
        "config": config,
        "graphs": graphs,
        "seeds": seeds,
        "episodes": episodes,
        "group_s": group_s,
        "group_compile_s": g_compile,
        "group_train_s": g_train,
        "separate_s": separate_s,
        "separate_compile_s": separate_compile,
        "separate_train_s": separate_train,
        "group_ratio": group_s / separate_s,
        "group_t_reward_mean": float(g_metrics["t_reward"].mean()),
        "separate_t_reward_mean": float(sum(float(m.mean()) for m in separate) / len(separate)),
    }
