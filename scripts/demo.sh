#!/usr/bin/env bash
# The main job: fly the bundled sine mission (the paper's Sec. V scenario) in the offline closed
# loop (plant + transverse controller) on both plant models and print the summaries.
# Sets itself up on first use (a virtual environment in .venv). Extra arguments go to simulate.
source "$(dirname "${BASH_SOURCE[0]}")/_env.sh"
mkdir -p out
for plant in paper rigid; do
    echo "== tpf-offboard simulate missions/sine.yaml --plant $plant"
    tpf-offboard simulate missions/sine.yaml --plant "$plant" \
        --summary-json "out/sine-$plant-summary.json" "$@" | sed -n '1,6p'
    echo "   (full summary: out/sine-$plant-summary.json)"
done
