#!/usr/bin/env bash
# The long learning runs of issue 22 (SPEC 7b), one after the other on the 2 cores, each resumed
# where an earlier session's was cut off.  Start it in the background and let it run across
# sessions:  nohup bash research/queue.sh > runs/queue.log 2>&1 &
# A finished run is skipped (its summary.json exists under runs/ or research/runs/); copy finished folders' outputs (not
# checkpoints) into research/runs/ to commit them.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
COMMON=(--budget 600000 --eval-every 30000 --checkpoint-every 30000 --quiet)

run() {  # run NAME ARGS...: one run folder under runs/, resumed if it has a checkpoint
  local name=$1; shift
  local out=runs/$name
  if [ -f "$out/summary.json" ] || [ -f "research/$out/summary.json" ]; then echo "$(date -u +%FT%TZ) $name: done"; return 0; fi
  local resume=()
  if [ -d "$out/checkpoints/state" ] && [ -n "$(ls -A "$out/checkpoints/state" 2>/dev/null)" ]; then resume=(--resume);
  elif [ -d "$out" ] && [ -n "$(ls -A "$out")" ]; then  # stopped before its first checkpoint: nothing to resume
    echo "$(date -u +%FT%TZ) $name: no checkpoint; its folder moved to $out.stale-$(date -u +%Y%m%dT%H%M%S), started afresh"
    mv "$out" "$out.stale-$(date -u +%Y%m%dT%H%M%S)"
  fi
  echo "$(date -u +%FT%TZ) $name: start ${resume[*]}"
  "$PY" experiments/run.py "${COMMON[@]}" "$@" --out "$out" "${resume[@]}"  # a run's own options win
  echo "$(date -u +%FT%TZ) $name: exit $?"
}

# fil and frl do not depend on the teacher: 1 seed each to 600K (frl below), each fits in one
# session (a checkout that is not kept between sessions loses the checkpoints under runs/)
run scratch_fil --algo fil --seeds 1
# learn-from-scratch with the pragmatic teachers (2 seeds x 600K each); hil first
run scratch_perf_hil --algo hil --teacher performance --seeds 2
run scratch_frl --algo frl --seeds 1
# from here one seed per run folder (--first-seed), drawn as one experiment by experiments/plot.py:
# on the 2 cores one lane runs as many requests/s as several together (docs/performance.md: 177/s
# in all for 1 lane and for 4; research/runs/*/summary.json: fil 1 seed 210/s, hil 2 seeds 197/s in
# all), and a folder of one seed finishes inside a session (the committed 600K folders of one
# seed: 46-62 minutes with the performance teacher, 2.2-2.4 hours with the language teacher)
for seed in 0 1; do
  run scratch_lang_hil_s$seed --algo hil --teacher language --seeds 1 --first-seed $seed
done
# hil's half of the controlled experiment of docs/reproduction.md (claim 2b): beta 1 -> 0 over
# half the budget; seed 0 first, seed 1 after the adaptation below
run scratch_hil_beta_decay_s0 --algo hil --seeds 1 --first-seed 0 --beta 1 --beta-end 0 --beta-decay 0.5
# seed 0 of ceil and ahil with the performance teacher first: their policies unlock the
# adaptation table (claim 4, ~1 hour for all six folders), the rest of the seeds come after
run scratch_perf_ceil_s0 --algo ceil --teacher performance --seeds 1 --first-seed 0
run scratch_perf_ahil_s0 --algo ahil --teacher performance --seeds 1 --first-seed 0
# ship each policy once (from the folders finished so far; never overwritten here, so every
# adaptation run of one algorithm starts from the same file), then adapt from it
ship_and_adapt() {
  for algo in ceil ahil; do
    if [ ! -f policies/${algo}_performance.npz ] && [ -f runs/scratch_perf_${algo}_s0/summary.json ]; then
      echo "$(date -u +%FT%TZ) ship $algo"
      "$PY" research/ship_policies.py --success 0.5 --algos $algo
    fi
  done
  for algo in ceil ahil; do
    if [ -f policies/${algo}_performance.npz ]; then bash research/adaptation.sh $algo; fi
  done
}
ship_and_adapt
run scratch_hil_beta_decay_s1 --algo hil --seeds 1 --first-seed 1 --beta 1 --beta-end 0 --beta-decay 0.5
run scratch_perf_ceil_s1 --algo ceil --teacher performance --seeds 1 --first-seed 1
run scratch_perf_ahil_s1 --algo ahil --teacher performance --seeds 1 --first-seed 1
# a learner whose seed 0 had no snapshot near the common success (ahil: none above 0.00) is
# shipped from both seeds now, if one comes within --max-gap; the others keep their file
ship_and_adapt
# ceil with the language teacher (claim 3c): ~2.2 hours a seed alone at ~80 requests/s, so a
# seed needs a session from its start
for seed in 0 1; do
  run scratch_lang_ceil_s$seed --algo ceil --teacher language --seeds 1 --first-seed $seed
done
# ceil's half of the controlled experiment (claim 2b; ~2.5 hours a seed alone at ~60 requests/s late
# in the run): seed 0, then seed 1; then the level claim, whose 2M runs come before the extra loop
# explanation
run scratch_ceil_beta_decay_s0 --algo ceil --seeds 1 --first-seed 0 --beta 1 --beta-end 0 --beta-decay 0.5
run scratch_ceil_beta_decay_s1 --algo ceil --seeds 1 --first-seed 1 --beta 1 --beta-end 0 --beta-decay 0.5
# the level claim (SPEC 7, claim 5): one ceil and one ahil seed of the performance teacher to 2M
# requests, on a transition ring that holds all 2M transitions (T2M: 2,000,000 / 400,000 /
# 100,000 records, ~0.9 GB).  docs/results.md, session 26: ceil's seed 0 fell ~100K requests
# after its transition ring first overwrote, with the default 500K ring (at 600K) and with a
# 1M ring (T1M, at 1,110K), so only a ring that never overwrites tests the levels at 2M on a
# learner that has not fallen.  Each run is ~2.4 hours alone at ~230 requests/s (Zen 5), ~3 at
# ~180 (Zen 1): at a session's end, stop it after a checkpoint and run research/handoff.sh NAME,
# then commit research/checkpoints/NAME; handback puts it back here next session.
T1M=(--replay-capacity 1500000 --set "replay_split=(0.6666666,0.2666667,0.0666667)")
T2M=(--replay-capacity 2500000 --set "replay_split=(0.8,0.16,0.04)")
handback() {  # a run kept across sessions by research/handoff.sh, put back where runs/ lost it
  local src=research/checkpoints/$1
  if [ -d "$src/state" ] && [ ! -d "runs/$1/checkpoints/state" ] && [ ! -f "research/runs/$1/summary.json" ]; then
    echo "$(date -u +%FT%TZ) $1: checkpoint $(ls "$src/state") put back from $src"
    mkdir -p "runs/$1/checkpoints" && cp "$src/config.json" "$src/metrics.csv" "runs/$1/" && cp -r "$src/state" "runs/$1/checkpoints/state"
  fi
}
for ckpt in research/checkpoints/*/; do [ -d "$ckpt" ] && handback "$(basename "$ckpt")"; done  # every run handed off
run levels_perf_ceil_s0_t2m --algo ceil --teacher performance --seeds 1 --first-seed 0 "${T2M[@]}" --budget 2000000
# ahil from seed 1: seed 0 never solved a layout in 600K (results.md, session 19), seed 1 did
run levels_perf_ahil_s1_t2m --algo ahil --teacher performance --seeds 1 --first-seed 1 "${T2M[@]}" --budget 2000000
# why ceil's level IV stays ~2% (docs/results.md, session 27): at the unseen layouts' start states
# its success head estimates ~0.3 for executing bake_pork (research/probes/root_gate.py), below
# the default preset's tau = 0.9, so the gate never opens where an episode starts and ceil talks
# down the tree; the few [do]s from the start (eps_do) score ~0.38 in training (eps_exec; 40 in the 2M outcome ring).  The
# test: the same run with tau = 0.3 to 600K (~45 minutes); prediction: [do] of bake_pork from the
# start in most episodes and a level-IV share well above the default's 0.02 at 600K.
run levels_perf_ceil_s0_t2m_tau03 --algo ceil --teacher performance --seeds 1 --first-seed 0 "${T2M[@]}" --tau 0.3
# more seeds of the performance teacher, before the explanations below (the issue asks for 4
# where the speed allows, a deliverable; the runs below test explanations; ceil's two
# seeds ended at 0.00 and 0.70, ahil's at 0.00 and 0.31): seeds 2 and 3 of hil, ceil and ahil,
# ~1 hour each alone, one folder per seed as above
for seed in 2 3; do
  for algo in hil ceil ahil; do
    run scratch_perf_${algo}_s$seed --algo $algo --teacher performance --seeds 1 --first-seed $seed
  done
done
# SPEC 7b: adaptation compares learners pre-trained to the same success.  ahil's policy was shipped
# at 0.65 (session 21: no ahil snapshot then within 0.1 of the common 0.5; ceil's 0.54, hil's
# 0.48); its seed 3 passes 0.48 at 270K, so ahil is shipped again from the snapshot closest to 0.5
# over its four seeds (where that is within the default --max-gap 0.1) and adapted again; the
# runs from the 0.65 policy are kept in research/superseded/.  Then what carrying rho over does:
# ceil's three adaptation settings again with rho started at 0 (--init-reset rho), ~20 minutes.
ahil_start=$("$PY" -c "import json, numpy as np; print(json.loads(str(np.load('policies/ahil_performance.npz')['meta']))['eval_success'])" 2>/dev/null)
if [ "$ahil_start" = 0.65 ] && [ -f runs/scratch_perf_ahil_s3/summary.json ]; then
  echo "$(date -u +%FT%TZ) ship ahil again (its file's success: $ahil_start)"
  "$PY" research/ship_policies.py --success 0.5 --algos ahil
fi
ahil_start=$("$PY" -c "import json, numpy as np; print(json.loads(str(np.load('policies/ahil_performance.npz')['meta']))['eval_success'])" 2>/dev/null)
if [ "$ahil_start" != 0.65 ]; then bash research/adaptation.sh ahil; fi
bash research/adaptation.sh --reset-rho ceil
# SPEC 7b asks for 4 seeds where a claim rests on a difference between algorithms, and 600K for
# learning from scratch.  Claim 6 (J_com matters with the pragmatic teachers, not the top-down
# one) had ahil's top-down half at 150K on 1 seed only; claim 2b (top-down: hil slower than
# ceil) rested on 2 seeds each.  So: ahil with the top-down teacher, seeds 0 and 1 first (~30
# minutes each alone), then seeds 2 and 3 of top-down hil (~15 minutes each) and ceil (~40), then
# ahil's seeds 2 and 3.  The top-down seeds 0-1 of hil and ceil are research/runs/bake_pork_hil and
# bake_pork_ceil_defaults (the same recipe; their config predates the level and rho rules, which
# the top-down teacher does not read).
for seed in 0 1; do
  run scratch_topdown_ahil_s$seed --algo ahil --teacher top_down --seeds 1 --first-seed $seed
done
for seed in 2 3; do
  for algo in hil ceil; do
    run scratch_topdown_${algo}_s$seed --algo $algo --teacher top_down --seeds 1 --first-seed $seed
  done
done
for seed in 2 3; do
  run scratch_topdown_ahil_s$seed --algo ahil --teacher top_down --seeds 1 --first-seed $seed
done
# ceil with tau 0.3 to 2M (claim 5; docs/results.md, session 29): at 600K its level IV was 0.23 of
# the utterances in the last interval and still rising (0.13 / 0.19 / 0.23 at 540K / 570K / 600K),
# but it came from [do]s of bake_pork after get_coal or hit_pig (level III, 0.69); the whole task
# was executed from the start in 11% of training episodes, scoring 0.24.  Prediction, committed
# before the run: at 2M level IV is 0.25-0.45 of the utterances in the last interval (the path
# [do] get_coal, [do] hit_pig, [do] bake_pork caps it near 1/3), not the paper's ~0.9, and the
# whole task is executed from the start in under a quarter of the training episodes.  Level IV
# above 0.5 would say the gate is the whole story.  The 600K run's final checkpoint and snapshots
# are under runs/ only (~100 MB, not committed): where they are lost, the same command from
# scratch to 2M instead.  Its requests/s fell as its episodes shortened (~300 early, 119-133 in
# its last 120K, alone), so at ~120/s the extension takes 3.3 hours or more, from scratch 4+.
TAU2M=runs/levels_perf_ceil_s0_t2m_tau03_2m
if [ -f $TAU2M/config.json ]; then  # begun: go on as it began (an extension or from scratch)
  grep -q '"extend": null' $TAU2M/config.json && tau2m_extend=no || tau2m_extend=yes
elif [ -d runs/levels_perf_ceil_s0_t2m_tau03/checkpoints/state/600000 ]; then tau2m_extend=yes
else tau2m_extend=no; fi
if [ $tau2m_extend = yes ]; then
  run levels_perf_ceil_s0_t2m_tau03_2m --algo ceil --teacher performance --seeds 1 --first-seed 0 "${T2M[@]}" --tau 0.3 \
    --budget 2000000 --extend runs/levels_perf_ceil_s0_t2m_tau03
else
  run levels_perf_ceil_s0_t2m_tau03_2m --algo ceil --teacher performance --seeds 1 --first-seed 0 "${T2M[@]}" --tau 0.3 \
    --budget 2000000
fi
# the 1M-ring run after its fall at 1,110K (stopped at 1,140K): does it come back by 2M? (~1 hour)
if [ -d runs/levels_perf_ceil_s0_t1m/checkpoints/state ]; then
  run levels_perf_ceil_s0_t1m --algo ceil --teacher performance --seeds 1 --first-seed 0 "${T1M[@]}" \
    --budget 2000000 --extend runs/replay_t1m_perf_ceil_s0
fi
# is the fall after the ring's first overwrite the performance teacher's alone?  The top-down
# runs (research/runs/bake_pork_ceil_defaults, 2 seeds) stopped at 600K, 100K requests after their
# 500K transition ring first overwrote, where the performance-teacher runs that fell fell (70-110K
# after it): ceil's top-down seed 0 on the default ring to 750K (~50 minutes) tells.
run ring_topdown_ceil_s0 --algo ceil --teacher top_down --seeds 1 --first-seed 0 --budget 750000
# the loop explanation (docs/results.md, session 22): ceil's performance-teacher seed 0 again, with
# the primitives that change nothing left out of self-imitation (not in the SPEC; ~1 hour); the
# same seed with the default went from 0.81 at 510K-540K to 0.00 at 600K in a PICKUP loop
run scratch_perf_ceil_s0_noops_drop --algo ceil --teacher performance --seeds 1 --first-seed 0 --set exec_noops=drop
