#!/usr/bin/env bash
# Create .venv and install bicl (editable) with the tested versions of constraints.txt.
#   bash scripts/install.sh          # the package
#   bash scripts/install.sh dev      # the package and its dev tools (pytest, hypothesis, ruff)
# PIP_CONSTRAINT (not -c) so the constraints also hold inside pip's isolated build environment.
set -euo pipefail
cd "$(dirname "$0")/.."
extra=${1:+[$1]}
export PIP_CONSTRAINT="$PWD/constraints.txt" PIP_DISABLE_PIP_VERSION_CHECK=1
python3 -m venv .venv
.venv/bin/python -m pip install -q pip
.venv/bin/python -m pip install -q -e ".$extra"
