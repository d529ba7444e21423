#!/usr/bin/env bash
# Run the lines of a job file (METHOD SCENARIO SEED STEPS) with at most SLOTS trainings
# at once, re-reading the file before each start (so the queue can be edited live).
# Each job: scripts/run_job.sh (one `intent-decision train` + a line in runs/logs/jobs.log).
#   nohup scripts/queue.sh scripts/table_jobs.txt > runs/logs/queue.log 2>&1 &
cd "$(dirname "$0")/.."
file=${1:-scripts/table_jobs.txt}; slots=${SLOTS:-2}; done_file=runs/logs/queue_started.txt
touch "$done_file"
while true; do
  next=$(grep -v '^\s*$' "$file" | grep -vxF -f "$done_file" | head -1)
  [[ -z $next ]] && break
  while (( $(pgrep -fc "run_job.sh") >= slots )); do sleep 5; done
  echo "$next" >> "$done_file"
  # shellcheck disable=SC2086
  scripts/run_job.sh $next &
  sleep 3
done
wait
echo "$(date -Is) queue empty"
