"""The XLA flags ``import bicl`` sets (docs/scale.md): single-threaded Eigen ops in every process,
so in-process runs use the ops of the Ray workers, and a user's own choice is kept."""

from __future__ import annotations

import os
import subprocess
import sys


def flags_after_import(xla_flags: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    code = "import os, bicl; print(os.environ.get('XLA_FLAGS', ''))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_import_turns_eigen_threads_off_and_the_workers_match():
    from bicl.experiments.scale.ray_backend import worker_env

    flags = flags_after_import(None)
    assert flags.count("--xla_cpu_multi_thread_eigen=false") == 1
    # a worker gets the driver's flags unchanged: the same ops as in process
    assert worker_env(2, 1, {"XLA_FLAGS": " ".join(flags)})["XLA_FLAGS"].split() == flags


def test_import_keeps_the_users_eigen_setting_and_other_flags():
    flags = flags_after_import("--xla_cpu_multi_thread_eigen=true --xla_dump_to=/tmp/x")
    assert "--xla_cpu_multi_thread_eigen=true" in flags and "--xla_dump_to=/tmp/x" in flags
    assert "--xla_cpu_multi_thread_eigen=false" not in flags
