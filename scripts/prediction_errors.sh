#!/usr/bin/env bash
# Held-out prediction error of the shipped checkpoints of our method on the first 30
# Table II evaluation episodes (seeds 10000..10029, never trained on; 30 episodes give
# thousands of scored futures per checkpoint), then the table:
#   scripts/prediction_errors.sh            -> results/prediction/*.json, results/prediction.md
cd "$(dirname "$0")/.."
out=results/prediction
mkdir -p "$out"
for s in straight_road intersection_v0 intersection_v1 roundabout; do
  for k in 1 2 3; do
    [[ -f $out/${s}_ours_seed$k.json ]] && continue
    .venv/bin/intent-decision evaluate --scenario "$s" --policy "checkpoints/$s/ours_seed$k.pt" \
      --method ours --episodes 30 --seed 10000 --prediction-error --no-progress \
      --out "$out/${s}_ours_seed$k.json" || exit 1
  done
done
.venv/bin/python scripts/summarize_prediction.py "$out" > results/prediction.md
