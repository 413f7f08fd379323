#!/usr/bin/env bash
# The study, started: server (API only), one worker lane per core, all at nice 19, and the
# ranking of their runs (rank.sh: the first in priority.txt first, the others at SCHED_IDLE).
cd /work/studyrun
nohup ./serve.sh >> serve.log 2>&1 &
sleep 20
for i in $(seq 1 "${LANES:-2}"); do nohup ./lanes.sh >> "lane$i.log" 2>&1 & done
nohup ./rank.sh >> rank.log 2>&1 &
