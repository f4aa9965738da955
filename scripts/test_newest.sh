#!/usr/bin/env bash
# Run ruff and the suite against the NEWEST versions pyproject.toml allows (no constraints), in
# .venv-newest. Run it before widening a version range, and to refresh the lock:
#   bash scripts/test_newest.sh               # test only
#   bash scripts/test_newest.sh --write-lock  # then, if everything passed, rewrite constraints.txt
set -euo pipefail
cd "$(dirname "$0")/.."
write_lock=0
if [[ "${1:-}" == "--write-lock" ]]; then write_lock=1; shift; fi
export PIP_DISABLE_PIP_VERSION_CHECK=1
rm -rf .venv-newest
python3 -m venv .venv-newest
.venv-newest/bin/python -m pip install -q --upgrade pip setuptools wheel
.venv-newest/bin/python -m pip install -q --upgrade -e ".[dev]"
.venv-newest/bin/python -m pip list --format=freeze | grep -iE \
    '^(jax|jaxlib|flax|optax|chex|flashbax|distrax|orbax-checkpoint|numpy|pettingzoo|gymnasium)=='
.venv-newest/bin/ruff check src tests examples scripts
HYPOTHESIS_PROFILE=ci .venv-newest/bin/python -m pytest -n 2 --dist loadfile -p no:cacheprovider "$@"
if (( write_lock )); then
    {
        sed -n '1,3p' constraints.txt
        .venv-newest/bin/python -m pip list --format=freeze | grep -iE '^(pip|setuptools|wheel)=='
        .venv-newest/bin/python -m pip freeze --exclude-editable | grep -v '^#'
    } > constraints.txt.new
    mv constraints.txt.new constraints.txt
    echo "constraints.txt rewritten from .venv-newest"
fi
