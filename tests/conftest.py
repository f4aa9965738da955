"""Suite-wide settings and fixtures.

Hypothesis profiles: ``ci`` (set by scripts/test.sh) draws the same examples on every run, so
CI cannot meet a new failing example by chance; ``dev`` (the default) draws fresh ones.

Compilation dominates the suite's time, so every test process (xdist workers and the CLI
subprocesses that tests start) shares one persistent XLA cache for the test run: a program
that another test already compiled, here or in another worker, is loaded instead."""

from __future__ import annotations

import os

import jax
import pytest
from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=50, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


@pytest.fixture(scope="session", autouse=True)
def compile_cache(tmp_path_factory):
    """The test run's persistent XLA cache (one directory for every xdist worker)."""
    from jax.experimental.compilation_cache import compilation_cache as cc

    root = tmp_path_factory.getbasetemp()
    shared = (root.parent if os.environ.get("PYTEST_XDIST_WORKER") else root) / "jax-cache"
    before = jax.config.jax_compilation_cache_dir
    env_before = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    jax.config.update("jax_compilation_cache_dir", str(shared))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(shared)  # subprocesses too
    cc.reset_cache()  # an import may already have initialised it (without a directory)
    yield shared
    jax.config.update("jax_compilation_cache_dir", before)
    if env_before is None:
        os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    else:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = env_before
    cc.reset_cache()
