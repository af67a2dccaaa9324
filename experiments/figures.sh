#!/usr/bin/env bash
# Regenerate every committed figure, and the per-seed tables of docs/runs.md, from the committed
# run folders (reads config.json and metrics.csv only; a few seconds).  Usage: bash experiments/figures.sh [PYTHON]
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${1:-.venv/bin/python}"
RUNS=research/runs
R=$RUNS
# the paper's panels: the five learners at the default recipe of their runs (ceil there: section
# 6's rule, do_rule=gate, as the labels say), up to 600K requests, one panel per setting, task and
# teacher (fil and frl, which no teacher steers, join every teacher's panel)
rm -f docs/figures/*.png docs/figures/variants/*.png
"$PY" experiments/plot.py "$R"/bake_pork_ceil_defaults "$R"/bake_pork_hil "$R"/scratch_topdown_ahil_s? \
  "$R"/scratch_fil "$R"/scratch_frl "$R"/scratch_perf_{ceil,ahil}_s? "$R"/scratch_perf_hil "$R"/scratch_perf_hil_s? \
  "$R"/scratch_lang_{ceil,hil}_s? "$R"/adapt_{env,beef,silver}_{ceil,ahil,hil} --out docs/figures \
  --labels algorithm --note "the committed runs of section 6's recipe (ceil and ahil by the gate, the paper's network; docs/runs.md)"
# the variants, each a figure of its own named for the question it answers (docs/results.md)
V=docs/figures/variants
"$PY" experiments/plot.py "$R"/bake_pork_ceil_defaults "$R"/bake_pork_ceil_paper "$R"/ceil_replay_ratio4 \
  "$R"/ceil_b96_rr6 "$R"/main_command --name recipe_paper_preset_replay_ratio_batch_budget --out $V
"$PY" experiments/plot.py "$R"/bake_pork_ceil_defaults "$R"/bake_pork_hil "$R"/scratch_{ceil,hil}_beta_decay_s? \
  --name follow_the_learner_later_beta_decay --out $V
"$PY" experiments/plot.py "$R"/scratch_perf_ceil_s0 "$R"/replay_t1m_perf_ceil_s0 "$R"/levels_perf_ceil_s0_t2m \
  "$R"/levels_perf_ahil_s1_t2m --name ring_overwrite_and_2m_levels --out $V
"$PY" experiments/plot.py "$R"/scratch_perf_ceil_s0 "$R"/levels_perf_ceil_s0_t2m_tau03 --name gate_tau03 --out $V
"$PY" experiments/plot.py "$R"/adapt_{env,beef,silver}_ceil "$R"/adapt_{env,beef,silver}_ceil_rho0 \
  --name adaptation_rho_carried_or_reset --out $V
"$PY" experiments/plot.py "$R"/bake_pork_hil "$R"/shape_hil_* --name encoder_shape --out $V
"$PY" experiments/plot.py "$R"/bake_pork_ceil_defaults "$R"/shape_ceil_* --name encoder_shape_ceil --out $V
# SPEC 7c's recipe on the get_coal proxy, one figure a question (docs/results.md, sessions 31-35)
P="$R"/proxy_coal
"$PY" experiments/plot.py "$P"_ceil "$P"_ceil_td1 "$P"_ceil_gate "$P"_ceil_head "$P"_hil \
  --name spec7c_where_j_com_lives_get_coal --out $V
"$PY" experiments/plot.py "$P"_ceil_head "$P"_ceil_head_paths "$P"_ceil_head_paths_tau05 "$P"_ceil_head_paths_tau02 \
  "$P"_ceil_head_outcome_decay "$P"_ceil_head_own25 "$P"_ceil_head_own10g "$P"_ceil_head_own10g_tau05 "$P"_hil_decay \
  --name spec7c_which_hindsight_labels_get_coal --out $V
"$PY" experiments/plot.py "$P"_ceil_head_own10x_tau05 "$P"_ceil_head_own10x_tau05_ring2k "$P"_ceil_head_own10x_tau05_ring2k_bound \
  "$P"_ceil_head_own10x_tau05_ring2k_mc "$P"_ceil_head_own10x_tau03_ring2k_mc "$P"_hil \
  --name spec7c_own_executions_q_com_target_and_tau_get_coal --out $V
# SPEC 7c's headline picture on the proxy: the teacher's effort per episode against requests
"$PY" -c "import sys; from ceil_jax import plotting as PL; print('wrote', PL.efficiency_figure(sys.argv[2:], sys.argv[1], 'SPEC 7c on the get_coal proxy, performance teacher: the effort per training episode'))" \
  $V/spec7c_efficiency_get_coal.png "$R"/proxy_coal_ceil_head "$R"/proxy_coal_ceil_head_paths "$R"/proxy_coal_ceil_head_paths_tau02 \
  "$R"/proxy_coal_ceil_gate "$R"/proxy_coal_hil "$R"/proxy_coal_ceil_head_own10x_tau05 "$R"/proxy_coal_ceil_head_own10x_tau05_ring2k \
  "$R"/proxy_coal_ceil_head_own10x_tau05_ring2k_mc "$R"/proxy_coal_ceil_head_own10x_tau03_ring2k_mc
# SPEC 7c's ceil on bake_pork, top-down teacher (the README's Quick start run, 4 seeds x 300K)
# beside section 6's ceil and hil on the same shape (2 seeds x 300K, same key): success, and the
# teacher's effort per training episode (issue 45's headline picture; the performance teacher's
# joins when its study runs end)
"$PY" experiments/plot.py "$R"/main_command_7c "$R"/shape_ceil_c64 "$R"/shape_hil_c64 \
  --name spec7c_bake_pork_top_down_300k --out $V
"$PY" -c "import sys; from ceil_jax import plotting as PL; print('wrote', PL.efficiency_figure(sys.argv[2:], sys.argv[1], 'bake_pork, top-down teacher, (16, 32, 64, 64): the effort per training episode'))" \
  $V/spec7c_efficiency_bake_pork_top_down.png "$R"/main_command_7c "$R"/shape_ceil_c64 "$R"/shape_hil_c64
# issue 45's cost sweep (research/cost_sweep.py; its figure redrawn from its summary.jsonl)
"$PY" research/cost_sweep.py --replot --out research/results/cost_sweep/get_coal_performance_120k >/dev/null
cp research/results/cost_sweep/get_coal_performance_120k/cost_sweep.png $V/cost_sweep_get_coal_performance.png
# the README's figure: ceil and hil from scratch, top-down teacher, 2 seeds x 600K requests
"$PY" experiments/plot.py "$RUNS"/bake_pork_ceil_defaults "$RUNS"/bake_pork_hil --out docs/figures/readme \
  --labels algorithm --note "section 6's recipe, the paper's network"
# every committed run's outcome per seed, rho at the end (experiments/run_table.py)
{
  echo "# Every committed run, per seed"
  echo
  echo "Generated by \`bash experiments/figures.sh\` from \`research/runs/*/\` (config.json and metrics.csv); do not"
  echo "edit by hand.  Seeds of one experiment trained in separate folders are one row group, with the"
  echo "mean over seeds (and, for the success columns, the min-max).  Columns: unseen success at request 0"
  echo "(an adaptation's transfer point), at the end and at best; requests to the first point at 50% and"
  echo "70%; and over the last evaluation interval: requests and cost per training episode, live"
  echo "accuracy, the evaluative share of the requests, SPEC 7c's calibration (start_estimate: the"
  echo "classifier's mean estimate for the main task at the unseen start states, beside final_success, the"
  echo "greedy success from them; do_q_gap: Q([do]) - the best talking Q where [do] was legal; '-' for runs"
  echo "from before they were measured), and the fraction of the learner's utterances at"
  echo "each level (by tree distance; levels I-IV, \`design.md\`, section 7b).  The commentary is in"
  echo "\`results.md\` and \`reproduction.md\`."
  echo
  "$PY" experiments/run_table.py "$RUNS"/*/
} > docs/runs.md
