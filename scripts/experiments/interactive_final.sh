#!/bin/bash
# The final Table II runs of the interactive planner (InteractiveConfig defaults = the best validation config).
# Two lanes in parallel (2-core machine), each run nice -n 10, logs under runs/interactive_planner/.
cd "$(dirname "$0")/../.." || exit 1
export PYTHONHASHSEED=0
S=scripts/experiments/interactive_planner.py
R=results/experiments/interactive_planner
mkdir -p runs/interactive_planner
run() {  # scenario seed episodes
  nice -n 10 .venv/bin/python $S checkpoints/$1/ours_plan_seed$2.pt --scenario $1 --episodes $3 \
    --table2 --out $R/table2_iter2_$1_ours_plan_seed$2.json > runs/interactive_planner/table2_iter2_$1_seed$2.log 2>&1
}
( run intersection_v0 1 100; run intersection_v1 2 100; run intersection_v0 3 100; run roundabout 1 50 ) &
( run intersection_v1 1 100; run intersection_v0 2 100; run intersection_v1 3 100; run straight_road 1 50 ) &
wait
