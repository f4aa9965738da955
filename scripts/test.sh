#!/usr/bin/env bash
# Install bicl with its dev tools and the ray extra (scripts/install.sh: tested versions from
# constraints.txt; Ray adds ~10 s to the install, so tests/test_ray_backend.py runs here rather
# than skipping) and run ruff (lint and the format check) and the test suite on 2 workers,
# with the derandomized hypothesis profile "ci".
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh dev,ray
.venv/bin/ruff check src tests examples scripts
.venv/bin/ruff format --check src tests examples scripts
export HYPOTHESIS_PROFILE=ci
if [ $# -gt 0 ]; then  # a selection of tests: run just those
  exec .venv/bin/python -m pytest -n 2 --dist loadfile -p no:cacheprovider "$@"
fi
# Ray starts threads and processes of its own inside the test process, so its tests get a
# process of their own rather than sharing an xdist worker with the rest of the suite (once,
# a worker that had run them aborted in a later JAX test)
.venv/bin/python -m pytest -n 2 --dist loadfile -p no:cacheprovider --ignore tests/test_ray_backend.py
.venv/bin/python -m pytest -p no:cacheprovider tests/test_ray_backend.py
