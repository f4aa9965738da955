"""XLA settings applied on ``import bicl``, before JAX initialises its CPU backend."""

import os as _os
from importlib import metadata as _metadata


def _prefer_plain_xla_cpu_fusions() -> None:
    # XLA's experimental YNNPACK fusions cost ~1.5x CPU time on our small per-robot ops (training
    # iterations, env steps). Opt out unless the user set the flag; verified on jaxlib 0.10 only
    # (an unknown flag is fatal to XLA), and only effective before JAX starts its CPU backend.
    flag = "xla_cpu_experimental_ynn_fusion_type"
    flags = _os.environ.get("XLA_FLAGS", "")
    try:
        version = _metadata.version("jaxlib")
    except _metadata.PackageNotFoundError:
        return
    if flag not in flags and version.startswith("0.10."):
        _os.environ["XLA_FLAGS"] = f"{flags} --{flag}=".strip()


_prefer_plain_xla_cpu_fusions()


SINGLE_THREAD_OPS = "--xla_cpu_multi_thread_eigen=false"  # also the Ray workers' (scale/)


def _one_thread_per_op() -> None:
    # Ray workers run single-threaded Eigen ops (several tasks share a node), and on some CPUs
    # the multi-threaded ops round differently (other params_sha256 on an AMD EPYC), so the
    # in-process backend runs them too: the same numbers in process and on Ray
    # (docs/scale.md). A user's own setting stays.
    flags = _os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        _os.environ["XLA_FLAGS"] = f"{flags} {SINGLE_THREAD_OPS}".strip()


_one_thread_per_op()


def _one_cpu_device_per_core() -> None:
    # The trainer splits a sweep's runs over every local device; on CPU that needs one device
    # per core (docs/performance.md). Only before JAX starts its CPU backend, and never over a
    # count the user chose (JAX_NUM_CPU_DEVICES or the XLA flag).
    if "JAX_NUM_CPU_DEVICES" in _os.environ or "device_count" in _os.environ.get("XLA_FLAGS", ""):
        return
    try:
        import jax

        jax.config.update("jax_num_cpu_devices", max(len(_os.sched_getaffinity(0)), 1))
    except (AttributeError, RuntimeError, ValueError):  # too late (backend up) or no such option
        pass


_one_cpu_device_per_core()
