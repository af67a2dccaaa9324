#!/usr/bin/env bash
# The long learning runs, one after the other on the 2 cores, each resumed where an earlier
# session's was cut off.  Start it in the background and let it run across sessions:
#   nohup bash research/queue.sh > runs/queue.log 2>&1 &
# A finished run is skipped (its summary.json exists under runs/ or research/runs/); copy a
# finished folder's outputs (not its checkpoints) into research/runs/ to commit them.  At a
# session's end, `bash research/handoff.sh NAME` keeps the unfinished run's latest checkpoint
# under research/checkpoints/NAME (commit it); run() below puts it back where runs/ lost it.
# The queue of issue 22 (SPEC 7b; its runs are research/runs/*) is in git history at ef29357; its
# unfinished runs of section 6's ceil (tau 0.3 to 2M, the 1M ring's continuation, ring_topdown,
# top-down seeds 2-3) were superseded by issue 45 (SPEC 7c) and taken off.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COMMON=(--eval-every 30000 --checkpoint-every 30000 --quiet)

run() {  # run NAME ARGS...: one run folder under runs/, resumed if it has a checkpoint
  local name=$1; shift
  local out=runs/$name
  if [ -f "$out/summary.json" ] || [ -f "research/$out/summary.json" ]; then echo "$(date -u +%FT%TZ) $name: done"; return 0; fi
  # a run kept across sessions by research/handoff.sh (a checkout that lost runs/, as the restart
  # before session 35 did): its checkpoint put back into runs/ to be resumed
  local kept=research/checkpoints/$name
  if [ -d "$kept/state" ] && [ ! -d "$out/checkpoints/state" ]; then
    echo "$(date -u +%FT%TZ) $name: checkpoint $(ls "$kept/state") put back from $kept"
    mkdir -p "$out/checkpoints" && cp "$kept/config.json" "$kept/metrics.csv" "$out/" && cp -r "$kept/state" "$out/checkpoints/state"
  fi
  local resume=()
  if [ -d "$out/checkpoints/state" ] && [ -n "$(ls -A "$out/checkpoints/state" 2>/dev/null)" ]; then resume=(--resume);
  elif [ -d "$out" ] && [ -n "$(ls -A "$out")" ]; then  # stopped before its first checkpoint: nothing to resume
    echo "$(date -u +%FT%TZ) $name: no checkpoint; its folder moved to $out.stale-$(date -u +%Y%m%dT%H%M%S), started afresh"
    mv "$out" "$out.stale-$(date -u +%Y%m%dT%H%M%S)"
  fi
  echo "$(date -u +%FT%TZ) $name: start ${resume[*]}"
  "$PY" experiments/run.py "${COMMON[@]}" "$@" --out "$out" "${resume[@]}"  # a run's own options win
  local rc=$?  # (read before the date's command substitution, which would reset it)
  echo "$(date -u +%FT%TZ) $name: exit $rc"
}

source_again() {  # source_again NAME ARGS...: a finished run an --extend reads, run again into
  # runs/NAME where the checkout lost its checkpoints (its committed outputs stay in research/runs;
  # on the same kind of CPU the run repeats to the bit)
  local name=$1; shift
  local out=runs/$name
  if [ -f "$out/summary.json" ] && [ -d "$out/checkpoints/state" ]; then return 0; fi
  [ -e "$out" ] && mv "$out" "$out.stale-$(date -u +%Y%m%dT%H%M%S)"
  echo "$(date -u +%FT%TZ) $name: run again for its checkpoints"
  "$PY" experiments/run.py --quiet "$@" --out "$out"
  echo "$(date -u +%FT%TZ) $name: exit $?"
}

# Issue 48, the encoder's shape: a screen with hil, top-down teacher, bake_pork, 2 seeds x 300K,
# key 0 (the committed reference with the paper's shape: research/runs/bake_pork_hil, 600K, the
# same key and seeds: 0.13 / 0.02 at 150K, 0.65 / 0.21 at 300K).  Cheapest first; forward MFLOP
# (XLA's count, early input, LayerNorm): paper 7.28, (16,32,64,96,64) 3.63, (16,32,64,64,64) 2.97,
# (16,32,64,64) 1.76.
C64=(--set "encoder=(16,32,64,64)")
run shape_hil_c64 --algo hil --seeds 2 --budget 300000 "${C64[@]}"
# Issue 45, the recipe within SPEC 7c on a cheap proxy first: get_coal (a tree of 3 levels below
# it), performance teacher, 2 seeds x 120K, on the cheapest shape above: ceil (7c: [do] in the
# argmax under the classifier's mask, hindsight labels) beside ceil with section 6's rule
# (do_rule=gate) and hil.  Read do_mask_open_share, do_argmax_share and do_q_gap* (metrics.csv):
# does the argmax ever pick [do] where the mask is open, and how far is Q([do]) from the best talk.
# (--set takes every FIELD=VALUE of a run at once: a second --set would replace the first)
PROXY=(--task get_coal --teacher performance --seeds 2 --budget 120000 --eval-every 10000 --checkpoint-every 20000)
run proxy_coal_ceil "${PROXY[@]}" --algo ceil "${C64[@]}"
# Measured there at 50K (seed 0): Q([do]) at the start states -0.23 (its TD target, -0.2: a [do]
# of the root ends the episode), the best talking Q +1.31, where J_com's value of talking the
# task through is about -0.3: the margin (lambda 0.8) lifts the labels' values, TD (weight 0.03)
# does not hold them, and TD's bootstrap carries the lift up the tree; do_q_gap -0.55 to -0.80 on
# both seeds, the argmax picks [do] at 0-23% of the few states where the mask opens.  Remedies
# that keep the paper's objective: the margin pushing only the competitors down (margin_push=down,
# the labels' values left to TD), and TD at weight 1 (SPEC 6's plain sum).
# Measured (docs/results.md, session 31): margin_push=down diverges within 10K (TD loss 134, live
# accuracy 0.11-0.15; stopped at 10K); TD at weight 1 keeps the gap (do_q_gap -0.82 at 70K) and
# learns slower.  The lift is structural: a bias b the margin adds at every state comes back
# through TD's bootstrap as b / (1 - gamma), while a [do] of the root ends the episode and has no
# bootstrap.  So J_com's values get a head of their own (jcom=head: trained by TD alone, on what
# the learner would do next), and [do] is decided by them; then the same with the hindsight
# judge that counts every move on a shortest path as no mistake (the classifier's estimate was
# 0.10-0.13 at the start states where the greedy success was 0.59-0.62, at 120K).
# (stopped at 10K: run proxy_coal_ceil_down "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" margin_push=down)
run proxy_coal_ceil_td1 "${PROXY[@]}" --algo ceil --td-weight 1 "${C64[@]}"
run proxy_coal_ceil_head "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" jcom=head
run proxy_coal_ceil_head_paths "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=shortest
# the mask at tau 0.9 was open at 0-8% of the talking decisions where [do] was legal (jcom=head,
# 80K): the gate SPEC 6's recipe chose for executions that succeed 95% of the time, against an
# estimate that the hindsight labels hold low; tau 0.5 with the same labels
run proxy_coal_ceil_head_paths_tau05 "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=shortest
# (the gate reference ran with 7c's hindsight labels: success_labels was left at its default)
run proxy_coal_ceil_gate "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" do_rule=gate
run proxy_coal_hil "${PROXY[@]}" --algo hil "${C64[@]}"
run shape_hil_c64x2 --algo hil --seeds 2 --budget 300000 --set "encoder=(16,32,64,64,64)"
# Session 32: the hindsight labels under-rate the learner because under beta 1 (the default
# recipe: a wrong talking decision is replaced by the teacher's answer) a talked instance never
# shows whether the learner's own policy would have recovered from a rejected decision.  With
# beta falling 1 -> 0 over the first half and the 'outcome' judge (a greedy decision applied as
# taken is judged by the instance's completion), the second half's talked instances are the
# learner's own policy: their labels measure what the test measures.  hil with the same schedule
# is the reference for what the schedule costs in learning.
DECAY=(--beta-end 0 --beta-decay 0.5)  # (options of their own: --set refuses them)
run proxy_coal_ceil_head_outcome_decay "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=outcome "${DECAY[@]}"
# Measured: with beta 1 -> 0 over the first 60K the learner follows itself too soon: 104-112
# requests and 3.8-4.3 cost an episode at 80K, 0.07 +/- 0.05 success at 120K, while the estimate
# was calibrated (0.008 against 0.01 at 80K).  The tau-0.5 twin was stopped at its start.
# (stopped: run proxy_coal_ceil_head_outcome_decay_tau05 ... --tau 0.5 ... "${DECAY[@]}")
# So a quarter of the episodes are the learner's own (beta 0 there, chosen by the start layout's
# hash) and only they give hindsight labels; the others keep the teacher's corrections.
OWN=(jcom=head hindsight_judge=outcome own_episodes=0.25)
run proxy_coal_ceil_head_own25 "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" "${OWN[@]}"
# Measured at 80K: own_episodes 0.25 learns far slower than the teacher's corrections everywhere
# (0.03 / 0.02 against 0.45 with jcom=head at beta 1; 53-57 requests an episode, the own episodes
# long), and the estimate still under-rates (0.002 / 0.009 against 0.03 / 0.02).  Its tau-0.5 twin
# was taken off.  The other way to a mask that opens where the learner is competent: keep the
# shortest-path judge (estimate ~0.2 where success is ~0.5-0.6, session 31) and set tau there.
run proxy_coal_ceil_head_paths_tau02 "${PROXY[@]}" --algo ceil --tau 0.2 --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=shortest
# own_episodes 0.25 at 120K: 0.19 / 0.21, the estimate 0.026 against the learner's 0.19 / 0.21:
# its own episodes explored (eps_talk 0.05, the explored decisions applied: a random [done] or
# push ends instances its greedy policy completes).  So in its own episodes the learner takes its
# greedy decisions, and a tenth of the episodes are its own.
run proxy_coal_ceil_head_own10g "${PROXY[@]}" --algo ceil --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=outcome own_episodes=0.1
# Measured there at 80-90K: the estimate at the start states 0.26 / 0.19 against 0.27 / 0.26 and
# 0.28 against 0.30: calibrated within 0.10 (every earlier label: a quarter to an eighth).  With
# the estimate meaning what it says, tau 0.5 opens the root where the learner completes it half
# the time.
run proxy_coal_ceil_head_own10g_tau05 "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=outcome own_episodes=0.1
run proxy_coal_hil_decay "${PROXY[@]}" --algo hil --set "encoder=(16,32,64,64)" "${DECAY[@]}"
# Measured there (docs/results.md, session 32): calibrated (0.26 / 0.32 against 0.33 / 0.36), but
# own episodes that talk cost requests (0.6x the talking ceil's success at 120K).  With own_mode
# 'execute' an own episode is a greedy execution of get_coal from the start (one evaluative
# request): the labels come from test episodes on training layouts at almost no request.
run proxy_coal_ceil_head_own10x_tau05 "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=outcome own_episodes=0.1 own_mode=execute
# Measured there: 0.47 / 0.51 at 120K (the talking ceil 0.51 / 0.54): own episodes that execute
# cost little learning; the estimate 0.29 / 0.38 against them, lagging a rising success because
# the outcome ring (10% of the replay) holds every label since the start (~0.07 a request).  The
# same with a 2,000-record outcome ring (the last ~30K requests' labels):
run proxy_coal_ceil_head_own10x_tau05_ring2k "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)"
# Measured: calibrated (mean |gap| 0.05 over 90K-120K), 0.43 / 0.48, cost 0.41 / 0.53 an episode
# (hil 0.51), level IV 4.2% / 1.4%: at the start states Q_com([do]) wins on seed 0 where the mask
# opens (88%), but on seed 1 Q_com rates the talk +0.32 (a cost-only value cannot exceed 0), so
# [do] never wins there.  So Q_com's TD bootstrap bounded by 0:
run proxy_coal_ceil_head_own10x_tau05_ring2k_bound "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head jcom_bound=zero hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)"
# Measured there: the bound lowers the cost per episode (0.41 / 0.43) but seed 1 still takes [do]
# at 1% of the open-mask decisions: Q_com rates the talk it would pick at -0.09 (a bound at 0 is
# looser than a root [do]'s -0.2), while talking an episode through costs ~0.4.  So Q_com without
# a bootstrap: regressed on the discounted return its episode actually paid from the decision on
# (jcom_target=mc, replay.returns); every run now reports return_gap (Q_com minus that return).
run proxy_coal_ceil_head_own10x_tau05_ring2k_mc "${PROXY[@]}" --algo ceil --tau 0.5 --set "encoder=(16,32,64,64)" jcom=head jcom_target=mc hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)"
# Measured there: 0.54 / 0.48 at 120K, cost 0.39 / 0.38 an episode (hil 0.51), 5.3 / 5.4 requests
# an episode (TD bounded: 8.2 / 25.1), level IV 7.6% / 10.1%, return_gap +0.02-0.04: adopted
# for the 7c recipe; the bake_pork study runs on issue 48's settled shape and remedy.
# Issue 48's shape screen, ceil's half: section 6's ceil (the rule of the committed reference
# research/runs/bake_pork_ceil_defaults, same key and seeds), so only the shape differs
run shape_ceil_c64 --algo ceil --seeds 2 --budget 300000 --set "encoder=(16,32,64,64)" do_rule=gate success_labels=outcomes
# Issue 48, item 3 on the cheapest shape: hil, performance teacher, 4 seeds x 600K (the committed
# paper-shape runs: research/runs/scratch_perf_hil (seeds 0-1), scratch_perf_hil_s2, _s3 (seed 3
# 0.00 at every point, a dormant encoder under get_stone))
run perf_hil_c64 --algo hil --teacher performance --seeds 4 --budget 600000 "${C64[@]}"
# Issue 45 on the proxy, run first in session 35 (the environment's restart lost runs/, the leaky run's 90K of checkpoints with it; the proxy is the short one): with Q_com on the episode's return
# (0.54 / 0.48 at 120K) the root executes in ~40% of the episodes and level IV is 7.6% / 10.1%
# of the utterances; the classifier's estimate (0.30 / 0.40 against 0.54 / 0.48) keeps the mask
# shut at tau 0.5 where the learner would complete the task.  The same at tau 0.3:
run proxy_coal_ceil_head_own10x_tau03_ring2k_mc "${PROXY[@]}" --algo ceil --tau 0.3 --set "encoder=(16,32,64,64)" jcom=head jcom_target=mc hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)"
# Measured on perf_hil_c64 (hil, performance teacher, c64, 4 seeds x 600K: 0.03 / 0.85 / 0.79 /
# 0.00; the paper's shape 0.84 / 0.78 / 0.82 / 0.00) at its 600K snapshots
# (research/results/probes/dormant_by_intention.jsonl):
# the failing seeds' last convolution is silent under one intention only (seed 0: 5 of 64
# channels positive anywhere under get_wood, 50-54 under the others; seed 3: 0 under get_stone,
# 59-63 under the others), and ReDo's score on a mixed batch flags 14-24 of its 64 channels in
# every seed, the healthy ones too.  The second remedy leaves a gradient through a unit that is
# negative on every input of one intention: leaky ReLU (slope 0.01), same shape, seeds and key;
# run before ReDo, whose mixed-batch score would not single the failing units out.
run perf_hil_c64_leaky --algo hil --teacher performance --seeds 4 --budget 600000 "${C64[@]}" activation=leaky_relu
# Measured on perf_hil_c64_leaky at 540K: 0.83 / 0.80 / 0.73 / 0.00 (ReLU: 0.03 / 0.85 / 0.79 /
# 0.00): leaky ReLU makes seed 0 learn, seed 3 fails as with ReLU at either shape.  Adopted with
# the cheapest shape; SPEC 7c's study (issue 45) on that recipe next, every field of the new
# default preset written out (tau 0.3: the mask of the get_coal proxy at tau 0.3), so the run
# does not depend on the commit it resumes under.
# The README's main command at the default recipe (issue 48, item 4), timed: exactly its options
# (the default preset is the recipe above; its evaluations every 15K) with the budget that the
# benchmark (964 requests/s for 4 seeds at the start, alone) and perf_ceil_7c's slowing (an
# execution's silent micro-steps cost acting time) put at about an hour.  RUN ALONE: no tests
# or benchmarks beside it.  Then the same run extended to 600K: ceil (7c) with the top-down
# teacher, 4 seeds, the study's run.
# Session 36: the default budget set to 300K (perf_ceil_7c's and this run's first 75K put 300K
# at about an hour: updates ~0.014 s each, an execution's silent micro-step ~1.3e-4 s), and the
# command run literally, alone, outside the queue (`experiments/run.py --algo ceil --seeds 4`), its
# folder moved here; the line below would run it again with the queue's checkpoint cadence.
run main_command_7c --algo ceil --seeds 4 --eval-every 15000
# (session 36: the two short runs of issue 48 first, each ~10 minutes, so they end in this session)
# The control of the leaky-ReLU result: perf_hil_c64 (ReLU) ran on a Zen 3 (cpu_id 25/1/1), the
# leaky run on this Zen 5 (26/2/1), and a run repeats to the bit only on one kind of CPU.  Seed 0
# with ReLU on the Zen 5 to 300K (on the Zen 3: 0.00-0.01 at every point; leaky on the Zen 5:
# 0.44 at 300K, 0.79 at 600K)
run control_perf_hil_c64_relu_s0 --algo hil --teacher performance --seeds 1 --first-seed 0 --budget 300000 --set "encoder=(16,32,64,64)" activation=relu
# Issue 48, item 3: the seed that fails on every shape and activation (hil, performance teacher,
# seed 3: silenced under get_stone down to the stride-2 conv at 600K with leaky ReLU, session 35),
# on the default recipe ((16,32,64,64), leaky ReLU) with ReDo (recycle.py): every 1,000 updates
# the units scoring at most 0.1 of their layer's mean recycled; everything else as
# perf_hil_c64_leaky's seed 3 (key 0).  ReDo's mixed-batch score did not single these units out
# at 600K (session 34), so this tests whether recycling from the start keeps them from going
# silent.  Then, if it learns, the 4 seeds (the others must stay where they were).
run redo_perf_hil_s3 --algo hil --teacher performance --seeds 1 --first-seed 3 --budget 600000 --set redo_every=1000 redo_threshold=0.1
# (session 36: perf_ceil_7c stopped at its lanes' ~180-300K and resumed after the main command
# above, so that the main command runs alone within one session)
S7C=(--set "encoder=(16,32,64,64)" activation=leaky_relu jcom=head jcom_target=mc hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)")
# (session 38: resumed under idle_lanes=skip, the new default, from the kept step 1,192,929; a
# resume may change that field, checkpoint.RESUME_FREE)
run perf_ceil_7c --algo ceil --teacher performance --seeds 4 --budget 600000 --tau 0.3 "${S7C[@]}"
# (session 38: main_command_7c run again at 7640dd0, bit for bit session 36's in 50 minutes, for
# its checkpoints, which the checkout had lost; the line below does that where they are gone)
source_again main_command_7c --algo ceil --seeds 4
run topdown_ceil_7c --algo ceil --seeds 4 --budget 600000 --eval-every 15000 --extend runs/main_command_7c
# SPEC 7c's study (issue 45), the rest, on the same recipe: ahil with the hindsight labels (its
# gate at the same tau), one ceil seed to 2M for the level claim
run perf_ahil_7c --algo ahil --teacher performance --seeds 4 --budget 600000 --tau 0.3 --set "encoder=(16,32,64,64)" activation=leaky_relu hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.5,0.498,0.002)"
# (a ring that holds every transition of the 2M, as the section-6 level run had: 2.5M records split 0.8 /
# 0.1992 / 0.0008, so the outcome ring keeps its 2,000 records)
run levels_perf_ceil_7c_s0_t2m --algo ceil --teacher performance --seeds 1 --budget 2000000 --replay-capacity 2500000 --tau 0.3 --set "encoder=(16,32,64,64)" activation=leaky_relu jcom=head jcom_target=mc hindsight_judge=outcome own_episodes=0.1 own_mode=execute "replay_split=(0.8,0.1992,0.0008)"
# Measured (session 36): redo_perf_hil_s3 0.00 at every point, live accuracy 0.47 (0.87 without
# ReDo): not the remedy, so the 4 seeds are taken off.
# (taken off: run perf_hil_c64_redo --algo hil --teacher performance --seeds 4 --budget 600000 --set redo_every=1000 redo_threshold=0.1)
# Session 36: control_perf_hil_c64_relu_s0 reached 0.56 at 300K with ReLU on the Zen 5 (leaky
# there 0.44; ReLU on the Zen 3 0.00), so leaky ReLU's gain on seed 0 was a draw of the machine.
# The 4 ReLU seeds on one machine, beside perf_hil_c64_leaky's, settle the activation:
run perf_hil_c64_relu_zen5 --algo hil --teacher performance --seeds 4 --budget 600000 --set "encoder=(16,32,64,64)" activation=relu
run shape_hil_no128 --algo hil --seeds 2 --budget 300000 --set "encoder=(16,32,64,96,64)"
