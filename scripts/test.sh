#!/usr/bin/env bash
# Set up a virtual environment with the dev extra and run the test suite (2 workers).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[dev]"
.venv/bin/ruff check src tests
.venv/bin/python -m pytest -n 2 -p no:cacheprovider "$@"
