#!/usr/bin/env bash
# The study, stopped without charging an attempt: lanes first (their workers checkpoint and
# requeue), then the server.
cd /work/studyrun
pkill -TERM -f "bash ./rank.sh"
pkill -TERM -f "bash ./lanes.sh"
for _ in $(seq 60); do pgrep -f "worker.cli.main worker" > /dev/null || break; sleep 2; done
pkill -TERM -f "worker.cli.main serve --port 8765"
