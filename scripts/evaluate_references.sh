#!/usr/bin/env bash
# Evaluate reference policies on the Table II evaluation seeds (10000..10099), writing
# results/reference/<scenario>_<policy>.{json,md}. Finished reports are skipped and an
# interrupted evaluation continues after its last finished episode, so rerunning the
# same command picks up where it stopped.
#   scripts/evaluate_references.sh [POLICY ...]      (default: lookahead lookahead_cv)
set -euo pipefail
cd "$(dirname "$0")/.."
policies=("${@:-lookahead lookahead_cv}")
# shellcheck disable=SC2206
policies=(${policies[*]})
for policy in "${policies[@]}"; do
  for scenario in intersection_v0 intersection_v1 roundabout straight_road; do
    out="results/reference/${scenario}_${policy}.json"
    if [[ -f "$out" ]]; then echo "done: $out"; continue; fi
    .venv/bin/intent-decision evaluate --scenario "$scenario" --policy "$policy" \
      --episodes 100 --seed 10000 --out "$out" --no-progress
  done
done
