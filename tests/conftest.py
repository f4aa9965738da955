"""Hypothesis profiles: ``ci`` (set by scripts/test.sh) draws the same examples on every run,
so CI cannot meet a new failing example by chance; ``dev`` (the default) draws fresh ones."""

from __future__ import annotations

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=50, print_blob=True)
settings.register_profile("dev", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))
