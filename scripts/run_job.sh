#!/usr/bin/env bash
# One Table II run: train, ship the checkpoint, evaluate it (100 episodes, seeds 10000..).
#   scripts/run_job.sh METHOD SCENARIO SEED STEPS
# = intent-decision train --method METHOD --scenario SCENARIO --timesteps STEPS --seed SEED
#   then copy final.{pt,zip} to checkpoints/SCENARIO/METHOD_seedSEED.* and evaluate it with
#   intent-decision reproduce --quick (which re-uses evaluations of unchanged checkpoints).
cd "$(dirname "$0")/.."
m=$1; s=$2; k=$3; n=$4
d=runs/$s/${m}_s$k
log=runs/logs/${s}_${m}_s$k.log
echo "$(date -Is) start $m $s s$k $n" >> runs/logs/jobs.log
start=$(date +%s)
PYTHONHASHSEED=0 .venv/bin/intent-decision train --method "$m" --scenario "$s" --timesteps "$n" \
  --seed "$k" --run-dir "$d" > "$log" 2>&1
rc=$?
echo "$(date -Is) end rc=$rc $m $s s$k $n wall_s=$(( $(date +%s) - start ))" >> runs/logs/jobs.log
[[ $rc == 0 ]] || exit $rc
.venv/bin/python -c "
from pathlib import Path
from intent_decision.evaluation.reproduce import export_checkpoint
export_checkpoint(Path('$d'), '$m', $k, Path('checkpoints/$s'))"
.venv/bin/intent-decision reproduce --quick --scenarios "$s" --methods "$m" --episodes 100 \
  --seed 10000 --out results --no-progress > "runs/logs/${s}_${m}_s${k}_eval.log" 2>&1
echo "$(date -Is) evaluated rc=$? $m $s s$k" >> runs/logs/jobs.log
