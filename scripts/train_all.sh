#!/usr/bin/env bash
# Train every run of the paper's Table II, then evaluate them (results/table2.{csv,md}).
#
#   mkdir -p runs && nohup scripts/train_all.sh > runs/train_all.log 2>&1 &
#   tail -f runs/train_all.log runs/logs/*.log
#
# The plan (same as the `reproduce` section of config/baselines.yaml):
#   ours, sb3_ppo: seeds 1 2;  ppo_ablation, sb3_dqn, sb3_a2c: seed 1;
#   TIMESTEPS env steps per run and scenario (below; override e.g. TIMESTEPS_ROUNDABOUT=...).
# Runs go to runs/<scenario>/<method>_s<seed>/ (intent-decision train's default layout);
# a run whose final checkpoint exists is skipped, an interrupted run of ours resumes.
# JOBS=2 runs two trainings at once (each already steps 2 environments; on a 2-core
# machine keep JOBS=1). SHIP=1 copies the final checkpoints into checkpoints/ at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${BIN:-.venv/bin/intent-decision}
JOBS=${JOBS:-1}
SHIP=${SHIP:-0}
SCENARIOS=${SCENARIOS:-"straight_road intersection_v0 intersection_v1 roundabout"}
declare -A TIMESTEPS=(
  [straight_road]=${TIMESTEPS_STRAIGHT_ROAD:-60000}
  [intersection_v0]=${TIMESTEPS_INTERSECTION_V0:-30000}
  [intersection_v1]=${TIMESTEPS_INTERSECTION_V1:-20000}
  [roundabout]=${TIMESTEPS_ROUNDABOUT:-20000}
)
declare -A SEEDS=(
  [ours]="1 2"
  [ppo_ablation]="1"
  [sb3_ppo]="1 2"
  [sb3_dqn]="1"
  [sb3_a2c]="1"
)
METHODS="ours ppo_ablation sb3_ppo sb3_dqn sb3_a2c"
LOGS=runs/logs
mkdir -p "$LOGS"
export PYTHONHASHSEED=0

jobs_file=$(mktemp)
trap 'rm -f "$jobs_file"' EXIT
for scenario in $SCENARIOS; do
  for method in $METHODS; do
    for seed in ${SEEDS[$method]}; do
      run_dir="runs/$scenario/${method}_s$seed"
      case $method in sb3_*) final="$run_dir/final.zip" ;; *) final="$run_dir/final.pt" ;; esac
      if [[ -f $final ]]; then
        echo "skip $run_dir (done)"
        continue
      fi
      resume=""
      [[ $method != sb3_* && -f $run_dir/checkpoints/latest.pt ]] && resume="--resume"
      if [[ $method == sb3_* && -d $run_dir ]]; then rm -rf "$run_dir"; fi  # restart SB3 runs
      echo "$BIN train --method $method --scenario $scenario --timesteps ${TIMESTEPS[$scenario]}" \
        "--seed $seed --run-dir $run_dir $resume > $LOGS/${scenario}_${method}_s$seed.log 2>&1" \
        >> "$jobs_file"
    done
  done
done

echo "$(date -Is) training $(wc -l < "$jobs_file") runs, $JOBS at a time"
# each line: one training command; a failed run is reported and the others go on
xargs -P "$JOBS" -I{} -d '\n' bash -c '{} && echo "$(date -Is) done: {}" || echo "$(date -Is) FAILED: {}"' < "$jobs_file"

echo "$(date -Is) evaluating (100 episodes per checkpoint, seeds 10000..10099)"
"$BIN" reproduce --runs runs --scenarios $SCENARIOS --out results --no-progress \
  > "$LOGS/reproduce.log" 2>&1
cat results/table2.md 2>/dev/null || true
if [[ $SHIP == 1 ]]; then
  for scenario in $SCENARIOS; do
    mkdir -p "checkpoints/$scenario"
    cp runs/checkpoints/"$scenario"/* "checkpoints/$scenario/"
  done
  echo "copied the final checkpoints into checkpoints/"
fi
echo "$(date -Is) all done"
