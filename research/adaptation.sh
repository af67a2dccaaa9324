#!/usr/bin/env bash
# Issue 22, item 4: adaptation from the shipped policies (experiments/ship_policies.py writes
# policies/<algo>_performance.npz), performance teacher, 10K requests, 4 seeds each; env_adapt,
# task_adapt bake_beef and task_adapt smelt_silver for ceil, ahil and hil.  Each run folder's
# summary.json holds the request-0 transfer point (start_success) beside the final success.
# Resumable like research/queue.sh:  nohup bash research/adaptation.sh [ALGO...] > runs/adaptation.log 2>&1 &
# (default: ceil ahil hil; name some to adapt from the policies shipped so far; --reset-rho first:
# see below)
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python

run() {  # run NAME ARGS...
  local name=$1; shift
  local out=runs/$name
  if [ -f "$out/summary.json" ] || [ -f "research/$out/summary.json" ]; then echo "$(date -u +%FT%TZ) $name: done"; return 0; fi
  local resume=()
  if [ -d "$out/checkpoints/state" ] && [ -n "$(ls -A "$out/checkpoints/state" 2>/dev/null)" ]; then resume=(--resume); fi
  echo "$(date -u +%FT%TZ) $name: start ${resume[*]}"
  "$PY" experiments/run.py "$@" --seeds 4 --quiet --out "$out" "${resume[@]}"
  echo "$(date -u +%FT%TZ) $name: exit $?"
}

# --reset-rho: the same runs with rho started at 0 instead of carried over (--init-reset rho;
# SPEC 7b: measure what is carried over), folders adapt_<setting>_<algo>_rho0
extra=() suffix=
if [ "${1:-}" = --reset-rho ]; then extra=(--init-reset rho) suffix=_rho0; shift; fi
algos=("$@")
[ ${#algos[@]} -gt 0 ] || algos=(ceil ahil hil)
for algo in "${algos[@]}"; do
  policy=policies/${algo}_performance.npz
  [ -f "$policy" ] || { echo "missing $policy: run experiments/ship_policies.py first"; exit 2; }
  run adapt_env_$algo$suffix --algo "$algo" --setting env_adapt --init "$policy" "${extra[@]}"
  run adapt_beef_$algo$suffix --algo "$algo" --setting task_adapt --task bake_beef --init "$policy" "${extra[@]}"
  run adapt_silver_$algo$suffix --algo "$algo" --setting task_adapt --task smelt_silver --init "$policy" "${extra[@]}"
done
