#!/usr/bin/env bash
# The benchmarks quoted in the README, on a quiet machine; outputs in results/bench/.
#   scripts/run_benches.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
out=results/bench
mkdir -p "$out"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=71
{ echo "# $(date -Is) $(nproc) cores, load: $(cut -d' ' -f1-3 /proc/loadavg)"
  for i in 1 2 3; do $PY bench/bench_decision.py --decisions 1000; done; } | tee "$out/decision.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY bench/bench_ops.py; } | tee "$out/ops.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY bench/bench_throughput.py --scenario straight_road --steps 4096 --repeats 5; } | tee "$out/throughput.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  for s in intersection_v1 roundabout; do
    $PY bench/bench_throughput.py --scenario $s --steps 4096 --sb3 table2
  done; } | tee "$out/throughput_other_scenarios.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY bench/bench_env_step.py --steps 1000
  for s in intersection_v0 intersection_v1 roundabout; do
    $PY bench/bench_env_step.py --scenario $s --steps 500 --plain-road
  done; } | tee "$out/env_step.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  for s in intersection_v1 roundabout; do $PY bench/bench_lookahead.py --scenario $s; done
} | tee "$out/lookahead.txt"
$PY bench/bench_ray.py --out "$out/ray.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY scripts/profile_collection.py; } | tee "$out/collection_profile.txt"
{ echo "# $(date -Is) load: $(cut -d' ' -f1-3 /proc/loadavg)"
  for b in numpy torch; do
    $PY bench/bench_ros_latency.py --steps 1000 --repeats 3 --layout separate --executor single \
      --backend $b
  done
  $PY bench/bench_ros_latency.py --steps 1000 --repeats 3 --layout separate --executor single \
    --rt-priority 10; } | tee "$out/ros_latency.txt"
# (not here, ~15 min: python scripts/check_backend_evaluations.py > $out/backend_agreement.txt)
