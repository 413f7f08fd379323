#!/usr/bin/env bash
# The study, started: server (API only) and one worker lane per core, all at nice 19.
cd /work/studyrun
nohup ./serve.sh >> serve.log 2>&1 &
sleep 20
for i in $(seq 1 "${LANES:-2}"); do nohup ./lanes.sh >> "lane$i.log" 2>&1 & done
