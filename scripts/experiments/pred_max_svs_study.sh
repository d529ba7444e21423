#!/usr/bin/env bash
# Side experiment: pred_max_svs 256 (the default) vs 64, seeds 1-3, all four scenarios at
# their Table II budgets. Seed 1 of both settings comes from the single-seed runs of
# results/experiments/pred_max_svs64/README.md (tags subprocess_layout and pred_max_svs64); this script
# trains seeds 2 and 3 one after another:
#   nohup scripts/experiments/pred_max_svs_study.sh train > runs/logs/pred_max_svs_study.log 2>&1 &
# then scores every run, seeds 1-3, on the 100 validation episodes (seeds 900000..900099,
# neither training nor Table II seeds), with the predictor's held-out ADE/FDE:
#   scripts/experiments/pred_max_svs_study.sh evaluate
# and, paired (every predictor on the same traffic: 30 validation episodes driven by
# `idle`, so the driving policy does not differ between the rows):
#   scripts/experiments/pred_max_svs_study.sh paired
# Run dirs: runs/experiments/{subprocess_layout,pred_max_svs64}/SCENARIO/ours_sSEED (the
# 256 runs of seeds 2-3 share seed 1's tag, whatever env layout trained them);
# results: results/experiments/pred_max_svs_study/.
cd "$(dirname "$0")/../.."
jobs=("straight_road 60000" "intersection_v0 30000" "intersection_v1 20000" "roundabout 20000")
run_dir() { echo "runs/experiments/$1/$2/ours_s$3"; }  # TAG SCENARIO SEED
phase=${1:?usage: $0 train|evaluate|paired}
if [[ $phase == train ]]; then
  for k in 2 3; do
    for job in "${jobs[@]}"; do set -- $job
      for tag in subprocess_layout pred_max_svs64; do
        d=$(run_dir $tag "$1" $k)
        [[ -f $d/final.pt ]] && continue
        cfg=(); [[ $tag == pred_max_svs64 ]] && cfg=(--config results/experiments/pred_max_svs64/config.yaml)
        echo "$(date -Is) start study $tag ours $1 s$k $2" >> runs/logs/jobs.log
        start=$(date +%s)
        PYTHONHASHSEED=0 .venv/bin/intent-decision train --method ours --scenario "$1" \
          --timesteps "$2" --seed $k "${cfg[@]}" --run-dir "$d" \
          > "runs/logs/study_${tag}_$1_s$k.log" 2>&1
        echo "$(date -Is) end rc=$? study $tag ours $1 s$k $2 wall_s=$(( $(date +%s) - start ))" >> runs/logs/jobs.log
      done
    done
  done
elif [[ $phase == evaluate || $phase == paired ]]; then
  out=results/experiments/pred_max_svs_study
  [[ $phase == paired ]] && out=$out/paired
  mkdir -p "$out"
  for k in 1 2 3; do
    for job in "${jobs[@]}"; do set -- $job
      for tag in subprocess_layout pred_max_svs64; do
        d=$(run_dir $tag "$1" $k)
        name=${tag/subprocess_layout/pred_max_svs256}
        [[ -f $out/${1}_${name}_s$k.json ]] && continue
        [[ -f $d/final.pt ]] || { echo "not trained yet: $d"; continue; }
        if [[ $phase == paired ]]; then
          .venv/bin/intent-decision evaluate --scenario "$1" --policy idle --predictor "$d/final.pt" \
            --episodes 30 --seed 900000 --no-progress --out "$out/${1}_${name}_s$k.json" || exit 1
          continue
        fi
        .venv/bin/intent-decision evaluate --scenario "$1" --policy "$d/final.pt" --method ours \
          --episodes 100 --seed 900000 --prediction-error --no-progress \
          --out "$out/${1}_${name}_s$k.json" || exit 1
        cp "$d/metrics.csv" "$out/${1}_${name}_s$k.metrics.csv"
      done
    done
  done
fi
