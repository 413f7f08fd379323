#!/usr/bin/env bash
# Ranks the lanes' runs every minute: the running run that priority.txt puts first trains at
# nice 19 (SCHED_OTHER), every other one at SCHED_IDLE, which gets only the CPU time the first
# leaves (its collector waits on the learner). So the runs finish one after another, each result
# committed hours sooner, at about the two lanes' throughput, and a machine lost mid-way loses
# less. Needs root (a SCHED_IDLE task raised back to SCHED_OTHER).
cd /work/studyrun
trap 'exit 0' TERM INT
while true; do
  first=1
  for id in $(cat priority.txt); do
    pids=$(pgrep -f -- "worker.cli.main worker .*--run $id\$")  # the worker and its collector
    [ -z "$pids" ] && continue
    for p in $pids; do
      if [ "$first" = 1 ]; then chrt --other -a -p 0 "$p"; else chrt --idle -a -p 0 "$p"; fi
    done
    first=0
  done
  sleep 60 & wait $!
done
