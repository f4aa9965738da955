"""The pure, vmapped trainer: ``make_train(algo, ...) -> train(keys, hps)`` in PureJaxRL style,
and the chunked form the CLI drives (same compiled program, called once per evaluation
interval, so it can show progress, checkpoint and resume bit-identically).

A *run* is one (seed, hyper-parameters) pair; all runs of a sweep share one compiled program,
vmapped over a leading run axis.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from bicl.errors import BiclError
from bicl.rl.algorithm import Algorithm, HParams
from bicl.rl.evaluation import evaluate
from bicl.tasks.protocol import padded_to


@struct.dataclass
class RunState:
    """Everything one run needs to continue: the learner state and its PRNG key, and the
    run's own environment when the runs of a program train on different instances of one
    task (``None``: every run trains on the algorithm's environment)."""

    algo: Any
    key: jax.Array
    env: Any = None


def stack_envs(envs: list) -> Any:
    """Environments of one task stacked on a leading run axis, so that each run of one program
    trains on its own instance (graph instances as data, ``docs/training.md``). Each is first
    brought to the group's common shapes by the task's ``padded_to``; they must then agree in
    every static field and array shape, else a :class:`BiclError` names the difference."""
    padded = [padded_to(e, envs) for e in envs]
    first = jax.tree.structure(padded[0])
    for i, e in enumerate(padded[1:], 1):
        if jax.tree.structure(e) != first:
            raise BiclError(
                f"environment {i} of the group differs from environment 0 in its static "
                "description (sizes, horizon, settings): they cannot share one program"
            )
        for a, b in zip(jax.tree.leaves(padded[0]), jax.tree.leaves(e), strict=True):
            if jnp.shape(a) != jnp.shape(b) or jnp.result_type(a) != jnp.result_type(b):
                raise BiclError(
                    f"environment {i} of the group has a parameter of shape {jnp.shape(b)} "
                    f"where environment 0 has {jnp.shape(a)}: they cannot share one program"
                )
    return jax.tree.map(lambda *leaves: jnp.stack([jnp.asarray(v) for v in leaves]), *padded)


def run_algorithm(algo: Algorithm, env: Any) -> Algorithm:
    """``algo`` over a run's own environment ``env`` (``RunState.env``), or ``algo`` itself
    when the run has none."""
    return algo if env is None else algo.on(env)


def init_runs(algo: Algorithm, keys: jax.Array, hps: HParams, envs: Any = None) -> RunState:
    """Initial states of every run (``keys`` [R, 2], ``hps`` leaves [R]; ``envs``: the runs'
    own environments from :func:`stack_envs`, or None)."""

    def one(key, hp, env):
        k_init, k_run = jax.random.split(key)
        a = run_algorithm(algo, env)
        return RunState(algo=a.init(k_init, hp), key=k_run, env=env)

    return jax.vmap(one)(keys, hps, envs)


def evaluate_run(algo: Algorithm, st: RunState, hp: HParams, key: jax.Array) -> dict:
    """RL-Reward (optimiser guards), T-Reward (decentralised), R-Gap at the current state."""
    algo = run_algorithm(algo, st.env)
    k_t, k_rl = jax.random.split(key)
    n = algo.train.eval_episodes
    t_reward = evaluate(algo.env, algo.decentralised_policy(st.algo), k_t, n)
    if algo.uses_optimiser:
        rl_reward = evaluate(algo.env, algo.training_policy(st.algo, hp), k_rl, n)
    else:
        rl_reward = t_reward
    return {"rl_reward": rl_reward, "t_reward": t_reward, "r_gap": rl_reward - t_reward}


#: name of the vmapped runs axis (loops with a data-dependent length keep one trip count per
#: block across it, see ``OffPolicyLoop``)
RUN_AXIS = "runs"


def make_chunk(algo: Algorithm, iterations: int):
    """``chunk(runs, hps) -> (runs, metrics)``: ``iterations`` training iterations of every run
    followed by one evaluation; metrics are per run (leading axis R).

    The runs are split over every local device (on CPU one device per core, set on ``import
    bicl``), padded with copies of the last run to a multiple of the device count; on each
    device they are vmapped in blocks of ``algo.train.run_batch`` (:func:`run_block`), blocks
    mapped in sequence. The same program on every backend (``docs/performance.md``).

    Over several devices each device runs its own share with no collective between them: the
    shares are padded and placed on the host and the results gathered there, so a device
    whose share takes longer (other c, other episode lengths) delays the chunk's return but
    never meets a rendezvous that XLA would abort the process on after its timeout.
    ``chunk.lower(runs, hps)`` lowers the program a call would run (for inspection)."""
    blocks = _device_program(algo, iterations)
    one_device = jax.jit(blocks)
    spread_by_devices: dict[int, tuple[Callable, NamedSharding]] = {}

    def program(runs: RunState, hps: HParams):
        """The jitted program a call runs, its arguments as placed, and the run count."""
        n_runs = jax.tree.leaves(hps)[0].shape[0]
        n = max(min(jax.local_device_count(), n_runs), 1)
        if n == 1:
            return one_device, (runs, hps), n_runs
        if n not in spread_by_devices:
            mesh = Mesh(np.asarray(jax.local_devices()[:n]), ("d",))
            spread = jax.shard_map(
                blocks, mesh=mesh, in_specs=P("d"), out_specs=P("d"), check_vma=False
            )
            spread_by_devices[n] = jax.jit(spread), NamedSharding(mesh, P("d"))
        spread, sharding = spread_by_devices[n]
        # pad on the host and place each device's share: no cross-device op in the program
        padded = _pad_to(jax.device_get((runs, hps)), -(-n_runs // n) * n, np)
        return spread, jax.device_put(padded, sharding), n_runs

    def chunk(runs: RunState, hps: HParams):
        fn, args, n_runs = program(runs, hps)
        out = fn(*args)
        if fn is one_device:
            return out
        # gathered on the host, then handed back as arrays of the default device
        return jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[:n_runs]), out)

    chunk.lower = lambda runs, hps: (lambda fn, args, _: fn.lower(*args))(*program(runs, hps))
    return chunk


def _device_program(algo: Algorithm, iterations: int):
    """One device's share of a chunk, ``blocks(runs, hps) -> (runs, metrics)``: blocks of
    :func:`run_block` vmapped runs, mapped in sequence."""

    def one(st: RunState, hp: HParams, axis_name: str | None = None):
        run_algo = run_algorithm(algo, st.env)

        def body(s, _):
            key, k_it = jax.random.split(s.key)
            a, m = run_algo.iteration(s.algo, hp, k_it, axis_name)
            return s.replace(algo=a, key=key), m

        st, ms = jax.lax.scan(body, st, None, length=iterations)
        key, k_eval = jax.random.split(st.key)
        st = st.replace(key=key)
        metrics = {k: v.mean() for k, v in ms.items()} if iterations else {}
        metrics.update(evaluate_run(algo, st, hp, k_eval))
        metrics["episode"] = st.algo.episode
        return st, metrics

    def blocks(runs: RunState, hps: HParams):
        n = jax.tree.leaves(hps)[0].shape[0]
        size = run_block(algo.train.run_batch, n)
        if size == 1:  # one unbatched run after another
            return jax.lax.map(lambda a: one(*a), (runs, hps))

        def block(a):
            return jax.vmap(lambda st, hp: one(st, hp, RUN_AXIS), axis_name=RUN_AXIS)(*a)

        if size >= n:
            return block((runs, hps))
        return _in_blocks(block, (runs, hps), size)

    return blocks


def _pad_to(tree, total: int, xp=jnp):
    """Leaves padded on axis 0 to ``total`` with copies of their last entry (``xp``: ``jnp``
    inside a program, ``np`` on the host)."""

    def pad(a):
        extra = total - a.shape[0]
        return a if extra == 0 else xp.concatenate([a, xp.repeat(a[-1:], extra, 0)])

    return jax.tree.map(pad, tree)


def _in_blocks(fn, tree, size: int):
    """``fn`` on consecutive blocks of ``size`` entries of axis 0 (the last one padded), in
    sequence (``lax.map``), outputs concatenated back to the inputs' length."""
    n = jax.tree.leaves(tree)[0].shape[0]
    n_blocks = -(-n // size)
    stacked = jax.tree.map(
        lambda a: a.reshape(n_blocks, size, *a.shape[1:]), _pad_to(tree, n_blocks * size)
    )
    out = jax.lax.map(fn, stacked)
    return jax.tree.map(lambda a: a.reshape(n_blocks * size, *a.shape[2:])[:n], out)


def run_block(run_batch: int, n_runs: int) -> int:
    """How many of one device's runs a vmapped block holds (``TrainConfig.run_batch``): ``-1``
    all of them; ``k > 0`` blocks of ``k``; ``0`` (auto) one at a time on CPU, all elsewhere
    (on XLA CPU a vmapped block of runs costs more than the same runs one after another,
    ``docs/performance.md``)."""
    if run_batch == 0:
        run_batch = 1 if jax.default_backend() == "cpu" else -1
    return n_runs if run_batch < 0 else min(run_batch, n_runs)


def make_train(algo: Algorithm, eval_points: int, iterations_per_eval: int):
    """PureJaxRL-style whole-training function: ``train(keys, hps, envs=None) -> (runs,
    metrics)`` runs ``eval_points`` chunks in one ``lax.scan`` (metrics stacked [eval_points,
    R]); ``envs`` (:func:`stack_envs`) gives each run its own environment."""

    chunk = _device_program(algo, iterations_per_eval)  # traced inside the scan: one device

    def train(keys: jax.Array, hps: HParams, envs: Any = None):
        runs = init_runs(algo, keys, hps, envs)

        def body(r, _):
            return chunk(r, hps)

        return jax.lax.scan(body, runs, None, length=eval_points)

    return jax.jit(train)


def stack_hparams(hps: list[HParams]) -> HParams:
    """Stack a list of HParams into one with leading run axis."""
    return jax.tree.map(lambda *v: jnp.asarray(v, jnp.float32), *hps)
