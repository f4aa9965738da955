#!/usr/bin/env bash
# Install bicl with its dev tools and the ray extra (scripts/install.sh: tested versions from
# constraints.txt; Ray adds ~10 s to the install, so tests/test_ray_backend.py runs here rather
# than skipping) and run ruff and the test suite on 2 workers, with the derandomized hypothesis
# profile "ci".
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh dev,ray
.venv/bin/ruff check src tests examples scripts
HYPOTHESIS_PROFILE=ci .venv/bin/python -m pytest -n 2 --dist loadfile -p no:cacheprovider "$@"
