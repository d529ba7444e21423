#!/usr/bin/env bash
# ours_shield on the Table II evaluation seeds (10000..10099): the shipped checkpoints of
# our method (checkpoints/<scenario>/ours_seed<K>.pt) with the prediction shield, default
# settings (intent_decision/planning/shield.py: ShieldConfig). Writes
# results/eval/<scenario>/ours_shield_seed<K>.{json,md}; finished reports are skipped and
# an interrupted evaluation continues after its last finished episode.
#   scripts/evaluate_shield.sh [SEED ...]      (default: 1 2 3)
set -euo pipefail
cd "$(dirname "$0")/.."
seeds=("${@:-1 2 3}")
# shellcheck disable=SC2206
seeds=(${seeds[*]})
for seed in "${seeds[@]}"; do
  for scenario in intersection_v0 intersection_v1 roundabout straight_road; do
    out="results/eval/${scenario}/ours_shield_seed${seed}.json"
    if [[ -f "$out" ]]; then echo "done: $out"; continue; fi
    .venv/bin/intent-decision evaluate --scenario "$scenario" \
      --policy "shield:checkpoints/${scenario}/ours_seed${seed}.pt" --method ours_shield \
      --episodes 100 --seed 10000 --out "$out" --no-progress
  done
done
