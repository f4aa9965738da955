"""Runs split over several devices (``trainer.make_chunk``): each device runs its own share with
no collective, so a device whose share takes far longer never trips XLA's rendezvous timeout
(which aborts the process), and a run computes the same on either device.

Each check runs in a subprocess with two CPU devices, whatever this machine's core count."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent(
    """
    import re, sys
    import jax, jax.numpy as jnp, numpy as np
    import bicl
    from bicl.algos.base import HParams, TrainConfig
    from bicl.algos.bicl import BiCL
    from bicl.rl.trainer import init_runs, make_chunk, stack_hparams

    class Slow(BiCL):
        # Bi-CL whose iteration first spins for a time proportional to hp.c
        def iteration(self, state, hp, key, axis_name=None):
            w = jnp.eye(32) * 0.5
            def body(a):
                return a[0] + 1, jnp.tanh(w @ a[1] + 0.1)
            n = (hp.c * SPIN).astype(jnp.int32)
            _, v = jax.lax.while_loop(lambda a: a[0] < n, body, (0, jnp.ones(32)))
            state, m = super().iteration(state, hp, key, axis_name)
            return state, dict(m, spin=v.sum())

    SPIN = int(sys.argv[1])
    assert jax.local_device_count() == 2
    env = bicl.make("route/N3_M3", max_steps=10)
    tc = TrainConfig(n_envs=2, eval_every=2, eval_episodes=1, batch_size=8, buffer_size=64,
                     warmup=8)
    algo = Slow(env, tc)
    # three runs over two devices: device 0 gets the two c = 0 runs, device 1 the slow one and
    # its padding copy
    cs = [0.0, 0.0, 1.0]
    hps = stack_hparams([HParams(c=c) for c in cs])
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    chunk = make_chunk(algo, 1)
    runs = init_runs(algo, keys, hps)
    hlo = chunk.lower(runs, hps).compile().as_text()
    found = sorted(set(re.findall(r"all-gather|all-reduce|all-to-all|collective-permute|"
                                  r"reduce-scatter|collective-broadcast", hlo)))
    print("collectives", found)
    runs, m = chunk(runs, hps)
    split = jax.tree.map(np.asarray, algo.parameters(runs.algo))
    # the same runs in another order, so each one runs on the other device or in another
    # place of its share: each run's parameters are the same bit for bit
    order = np.asarray([2, 0, 1])
    hps2 = stack_hparams([HParams(c=cs[i]) for i in order])
    r, _ = chunk(init_runs(algo, keys[order], hps2), hps2)
    moved = jax.tree.map(np.asarray, algo.parameters(r.algo))
    for j, i in enumerate(order):
        same = jax.tree.map(lambda a, b: bool(np.array_equal(a[i], b[j])), split, moved)
        print("run", i, "same", all(jax.tree.leaves(same)))
    print("spin", np.asarray(m["spin"]).tolist())
    """
)


def run_two_devices(spin: int) -> str:
    env = dict(os.environ, JAX_NUM_CPU_DEVICES="2")
    # a rendezvous of the two devices would now abort the process after one second
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_cpu_collective_call_terminate_timeout_seconds=1"
        " --xla_cpu_collective_timeout_seconds=1"
        " --xla_cpu_collective_call_warn_stuck_timeout_seconds=1"
    ).strip()
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(spin)], env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_unequal_shares_run_to_the_end_without_a_collective_on_either_device_alike():
    out = run_two_devices(spin=5_000)
    assert "collectives []" in out, out
    for i in range(3):
        assert f"run {i} same True" in out, out
    spin = [line for line in out.splitlines() if line.startswith("spin")][0]
    assert spin.count("32.0") == 2, out  # the c = 0 runs did not spin, the c = 1 run did
