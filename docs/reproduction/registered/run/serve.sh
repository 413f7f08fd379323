#!/usr/bin/env bash
# The study server: code: /work/studycode2 (e4b79a1 + learner_masks, so that it accepts the mask check's configs; the server trains nothing), database and checkpoints here.
cd /work/studyrun
export PYTHONPATH=/work/studycode2 UGARL_STUDIES_DIR=/work/studycode/studies
exec nice -n 19 /work/main/.venv/bin/python -m worker.cli.main serve --port 8765 --workers "${UGARL_LOCAL_WORKERS:-0}" \
  --database-url sqlite:////work/studyrun/experiments.db --data-dir /work/studyrun/data
