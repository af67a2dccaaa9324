"""Test-time evaluation with a little exploration: the SPEC 4 evaluation of a snapshot (the learner
alone executing the main task on the fixed unseen layouts) where each decision is, with
probability ``eps``, a uniform legal decision instead of the greedy one
(``diagnostics.noisy_evaluator``, under the run's values).

The paper's metric is the greedy one (eps 0), and every run folder's curve is greedy.  A greedy
policy that picks a decision which changes nothing (PICKUP on an empty cell, a craft already made)
repeats it until the cap, while training executions, with eps_exec 0.03, break such loops
(docs/results.md, 2026-12-18).  This probe measures how much of a greedy zero is that loop: the
same snapshot, the same layouts, at eps 0 (reproduces the recorded ``eval_success``) and at the
training's eps_exec.  ``[do]``'s gate is never opened by chance (eps_do 0); evaluation starts
inside the execution of the root, so the gate is not consulted anyway.

    python research/probes/noisy_eval.py runs/scratch_perf_ahil_s0 300032 600032 --eps 0 0.03
    python research/probes/noisy_eval.py policies/ceil_performance.npz --eps 0 0.03 0.1

One JSON line per (snapshot, eps), appended to --out.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import snapshots as SN


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Evaluate snapshots on the unseen layouts greedily and with exploration eps.")
    ap.add_argument("path", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.03], help="exploration rates (default 0 0.03)")
    ap.add_argument("--repeats", type=int, default=3, help="evaluations with different keys per eps > 0 (default 3)")
    ap.add_argument("--layouts", type=int, default=None, help="the first N evaluation layouts (default the run's eval_layouts)")
    ap.add_argument("--out", default="research/results/probes/noisy_eval.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    bad = [e for e in args.eps if not 0 <= e <= 1]
    if bad or args.repeats < 1 or (args.layouts is not None and args.layouts < 1):
        print(f"error: --eps must lie in [0, 1] (got {bad}), --repeats >= 1, --layouts >= 1", file=sys.stderr)
        return 2
    try:
        config, values, snaps = SN.probe_targets(args.path, args.requests, args.lane)
        D.require_hierarchical(config, args.path)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    n = args.layouts or config.eval_layouts
    evaluate = D.noisy_evaluator(config, values, n)
    for label, path in snaps:
        params, known = SN.policy_params(path, config)
        for eps in args.eps:
            evs = [evaluate(params, known, eps, r) for r in range(args.repeats if eps > 0 else 1)]
            rates = [ev.rate for ev in evs]
            D.emit({**label, "probe": "noisy_eval", "layouts": n, "eps": eps, "success_mean": round(float(np.mean(rates)), 4),
                    "success_per_repeat": rates, "mean_steps": round(float(np.mean([ev.steps.mean() for ev in evs])), 1)},
                   args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
