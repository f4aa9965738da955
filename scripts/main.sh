#!/usr/bin/env bash
# Install bicl (scripts/install.sh: tested versions from constraints.txt) and run the main job:
# Bi-CL trained on the default route scenario (route/N3_M3: 3 robots, 3 adversaries), c = 10,
# 2 seeds in one program. 3000 episodes with the penalty schedule's midpoint h at half the budget
# (the paper pairs h = 3000 with 6000 episodes), about 10 minutes on 2 CPU cores. It ends printing
# the summary table (T-Reward with its 95% CI, RL-Reward, R-Gap, convergence, the naive and
# random teams, the exact optimum) and the paths of runs/main/report.md and its plots.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
.venv/bin/bicl train --env route/N3_M3 --c 10 --seeds 2 --episodes 3000 --config h=1500 \
    --out runs/main --force
