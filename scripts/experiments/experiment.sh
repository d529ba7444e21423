#!/usr/bin/env bash
# A side experiment (not part of Table II): train METHOD on SCENARIO for STEPS with
# optional training-only reward-weight overrides (e.g. "w_col=-20", "" for none) and an
# optional YAML of JointPPOConfig fields (e.g. config/experiments/n_steps_256.yaml), then
# evaluate the final checkpoint on 100 *validation* episodes (seeds 900000..900099:
# neither training nor Table II evaluation seeds).
#   scripts/experiments/experiment.sh METHOD SCENARIO SEED STEPS TAG "w_col=-20 [w_rel=10 ...]" [CONFIG]
# Writes runs/experiments/TAG/SCENARIO/METHOD_sSEED/ and results/experiments/TAG/. The same
# command again resumes an interrupted run from its last checkpoint (our learner).
cd "$(dirname "$0")/../.."
m=$1; s=$2; k=$3; n=$4; tag=$5; rewards=$6; config=${7:-}
d=runs/experiments/$tag/$s/${m}_s$k
out=results/experiments/$tag
mkdir -p "$out" runs/logs
args=()
for r in $rewards; do args+=(--reward "$r"); done
[[ -n $config ]] && args+=(--config "$config")
[[ -f $d/metrics.csv && $m != sb3_* ]] && args+=(--resume)
log=runs/logs/experiment_${tag}_${s}_${m}_s$k.log
echo "$(date -Is) start experiment $tag $m $s s$k $n [$rewards] ${config}" >> runs/logs/jobs.log
start=$(date +%s)
PYTHONHASHSEED=0 .venv/bin/intent-decision train --method "$m" --scenario "$s" --timesteps "$n" \
  --seed "$k" --run-dir "$d" "${args[@]}" > "$log" 2>&1
rc=$?
echo "$(date -Is) end rc=$rc experiment $tag $m $s s$k $n wall_s=$(( $(date +%s) - start ))" >> runs/logs/jobs.log
[[ $rc == 0 ]] || exit $rc
ckpt=$d/final.pt; [[ -f $ckpt ]] || ckpt=$d/final.zip
.venv/bin/intent-decision evaluate --scenario "$s" --policy "$ckpt" --method "$m" \
  --episodes 100 --seed 900000 --out "$out/${s}_${m}_s$k.json" --no-progress > "$log.eval" 2>&1
cp "$d/metrics.csv" "$out/${s}_${m}_s$k.metrics.csv"
echo "$(date -Is) evaluated rc=$? experiment $tag $m $s s$k" >> runs/logs/jobs.log
