#!/usr/bin/env bash
# Regenerate every committed figure from the committed run folders (reads config.json and
# metrics.csv only; a few seconds).  Usage: bash experiments/figures.sh [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-.venv/bin/python}"
RUNS=research/runs
# the paper's comparisons: one panel per setting, task and teacher, every run of it
"$PY" experiments/plot.py "$RUNS"/*/ --out docs/figures
# the README's figure: ceil and hil from scratch, top-down teacher, 2 seeds x 600K requests
"$PY" experiments/plot.py "$RUNS"/bake_pork_ceil_defaults "$RUNS"/bake_pork_hil --out docs/figures/readme
