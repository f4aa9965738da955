#!/usr/bin/env bash
# Set up a virtual environment and run the main job: Bi-CL trained on the default route scenario
# (route/N3_M3: 3 robots, 3 adversaries), c = 10, 2 seeds in one vmapped program. 3000 episodes
# with the penalty schedule's midpoint h at half the budget (the paper pairs h = 3000 with 6000
# episodes), a few minutes on 2 CPU cores. It ends printing the summary table (T-Reward with its
# 95% CI, RL-Reward, R-Gap, convergence, the naive and random teams) and the paths of
# runs/main/report.md and its plots.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e .
.venv/bin/bicl train --env route/N3_M3 --c 10 --seeds 2 --episodes 3000 --config h=1500 \
    --out runs/main --force
