#!/usr/bin/env bash
# The main job: set up (or reuse) the venv, then run a real multi-process CMDF network
# (plant, one process per sensor, monitor) over DDS on this host, print the per-sensor indices
# and write a PNG of their traces. Extra arguments go to cmdf-launch, e.g. `--steps 200`.
source "$(dirname "$0")/env.sh"
cd "$CMDF_ROOT"
mkdir -p out
exec cmdf-launch config/scenarios/cv2d.yaml --steps 100 --seed 1 \
    --record out/demo_record.jsonl --plot out/demo_traces.png "$@"
