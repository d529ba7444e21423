#!/usr/bin/env bash
# usage: run_job.sh METHOD SCENARIO SEED STEPS
cd "$(dirname "$0")/.."
m=$1; s=$2; k=$3; n=$4
d=runs/$s/${m}_s$k
log=runs/logs/${s}_${m}_s$k.log
echo "$(date -Is) start $m $s s$k $n" >> runs/logs/jobs.log
start=$(date +%s)
PYTHONHASHSEED=0 .venv/bin/intent-decision train --method $m --scenario $s --timesteps $n --seed $k --run-dir $d > $log 2>&1
rc=$?
echo "$(date -Is) end rc=$rc $m $s s$k $n wall_s=$(( $(date +%s) - start ))" >> runs/logs/jobs.log
