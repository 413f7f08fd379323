#!/usr/bin/env bash
# One lane of study workers: trains the queued runs in the order of priority.txt, one
# `worker --run ID` at a time, and sleeps when none of them is queued (no `--once`: a worker of
# the wrong code must never claim a run). Code: the study's pinned e4b79a1 (/work/studycode),
# except runs whose config sets learner_masks (the per-row mask check), which need
# /work/studycode2 (branch study-masks, 2937e10 = e4b79a1 + that mode). Start one lane per
# core, with the server at --workers 0. Stop gracefully with SIGTERM (the worker checkpoints
# and requeues).
cd /work/studyrun
child=""
trap '[ -n "$child" ] && kill -TERM "$child" && wait "$child"; exit 0' TERM INT
next() {
  for id in $(cat priority.txt); do
    st=$(sqlite3 -readonly experiments.db "select status from runs where id=$id")
    [ "$st" = queued ] && { echo "$id"; return; }
  done
}
while true; do
  id=$(next)
  if [ -z "$id" ]; then
    sleep 60 & child=$!; wait "$child"; child=""; continue
  fi
  masks=$(sqlite3 -readonly experiments.db "select json_extract(config, '\$.learner_masks') from runs where id=$id")
  code=/work/studycode; [ -n "$masks" ] && code=/work/studycode2
  PYTHONPATH=$code nice -n 19 /work/main/.venv/bin/python -m worker.cli.main worker \
    --api http://127.0.0.1:8765 --run "$id" &
  child=$!
  wait "$child"
  child=""
  sleep 5
done
