#!/usr/bin/env bash
# Side experiment residual_cv, prediction error: the residual-over-constant-velocity
# predictor (trained by `scripts/experiments/experiment.sh ours S 1 N residual_cv ""
# config/experiments/residual_cv.yaml`; its final.pt copied to
# checkpoints/experiments/residual_cv/S_ours_s1.pt) scored on the same traffic as the shipped seed-1
# row of results/prediction.md: the shipped ours_seed1 policy drives the first 30 Table II
# evaluation episodes (seeds 10000..10029) and `--predictor` scores the residual model's
# predictor on them. Then a table beside the shipped predictor and constant velocity.
#   scripts/experiments/residual_cv_prediction.sh   -> results/experiments/residual_cv/prediction.md
cd "$(dirname "$0")/../.."
out=results/experiments/residual_cv
for s in straight_road intersection_v0 intersection_v1 roundabout; do
  .venv/bin/intent-decision evaluate --scenario "$s" --policy "checkpoints/$s/ours_seed1.pt" \
    --predictor "$out/checkpoints/${s}_ours_s1.pt" --method ours \
    --episodes 30 --seed 10000 --no-progress --out "$out/${s}_prediction.json" || exit 1
done
.venv/bin/python - "$out" > "$out/prediction.md" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("Prediction error [m] on the traffic of the shipped ours_seed1 policy, seeds 10000..10029 "
      "(command: `scripts/experiments/residual_cv_prediction.sh`). Shipped: results/prediction/S_ours_seed1.json.\n")
print("| scenario | samples | shipped ADE | FDE | residual_cv ADE | FDE | CV ADE | FDE | error at 0.2 s: shipped / residual_cv / CV |")
print("|---|---|---|---|---|---|---|---|---|")
for s in ("straight_road", "intersection_v0", "intersection_v1", "roundabout"):
    new = json.loads((out / f"{s}_prediction.json").read_text())["prediction"]
    old = json.loads(Path(f"results/prediction/{s}_ours_seed1.json").read_text())["prediction"]
    assert old["constant_velocity"]["samples"] == new["constant_velocity"]["samples"], s
    o, n, c = old["predictor"], new["predictor"], new["constant_velocity"]
    print(f"| {s} | {c['samples']} | {o['ade_m']:.3f} | {o['fde_m']:.3f} | {n['ade_m']:.3f} | "
          f"{n['fde_m']:.3f} | {c['ade_m']:.3f} | {c['fde_m']:.3f} | "
          f"{o['by_step_m'][0]:.3f} / {n['by_step_m'][0]:.3f} / {c['by_step_m'][0]:.3f} |")
PY
