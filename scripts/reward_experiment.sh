#!/usr/bin/env bash
# A training-reward experiment (not part of Table II): train METHOD on SCENARIO with the
# reward weight overrides REWARD (e.g. "w_col=-20"), then evaluate the final checkpoint on
# 100 *validation* episodes (seeds 900000..900099: neither training nor Table II seeds).
#   scripts/reward_experiment.sh METHOD SCENARIO SEED STEPS TAG "w_col=-20 [w_rel=10 ...]"
# Writes runs/reward_exp/TAG/SCENARIO/METHOD_sSEED/ and results/reward_experiment/TAG/.
cd "$(dirname "$0")/.."
m=$1; s=$2; k=$3; n=$4; tag=$5; rewards=$6
d=runs/reward_exp/$tag/$s/${m}_s$k
out=results/reward_experiment/$tag
mkdir -p "$out" runs/logs
args=()
for r in $rewards; do args+=(--reward "$r"); done
log=runs/logs/reward_${tag}_${s}_${m}_s$k.log
echo "$(date -Is) start reward-exp $tag $m $s s$k $n [$rewards]" >> runs/logs/jobs.log
start=$(date +%s)
PYTHONHASHSEED=0 .venv/bin/intent-decision train --method "$m" --scenario "$s" --timesteps "$n" \
  --seed "$k" --run-dir "$d" "${args[@]}" > "$log" 2>&1
rc=$?
echo "$(date -Is) end rc=$rc reward-exp $tag $m $s s$k $n wall_s=$(( $(date +%s) - start ))" >> runs/logs/jobs.log
[[ $rc == 0 ]] || exit $rc
ckpt=$d/final.pt; [[ -f $ckpt ]] || ckpt=$d/final.zip
.venv/bin/intent-decision evaluate --scenario "$s" --policy "$ckpt" --method "$m" \
  --episodes 100 --seed 900000 --out "$out/${s}_${m}_s$k.json" --no-progress > "$log.eval" 2>&1
cp "$d/metrics.csv" "$out/${s}_${m}_s$k.metrics.csv"
echo "$(date -Is) evaluated rc=$? reward-exp $tag $m $s s$k" >> runs/logs/jobs.log
