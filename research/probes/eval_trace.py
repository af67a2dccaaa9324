"""Where test-time evaluation fails: runs the greedy test-time evaluation (SPEC 4: [do] at the
root, the learner's own decisions, no exploration) of a snapshot on unseen layouts, asks the
oracle at every decision what the top-down teacher would have accepted, and summarises how the
episodes went (``diagnostics.trace_greedy``, which ``--trace`` of ``learning_curve.py``,
``expert_cloning.py`` and ``margin_probe.py`` runs too).

It traces the evaluated snapshots of a run folder (``checkpoints/evals``, written by
``experiments/run.py``) at the named request counts, or one policy file, one JSON line each,
appended to --out:

    python research/probes/eval_trace.py runs/scratch_hil_beta_decay_s0 210944 390144 --layouts 50
"""
from __future__ import annotations

import argparse
import sys

from ceil_jax import diagnostics as D
from ceil_jax import snapshots as SN


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Trace the greedy evaluation of a run folder's evaluated snapshots.")
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=100, help="the first N evaluation layouts (default 100)")
    ap.add_argument("--out", default="research/results/probes/eval_trace.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    try:
        config, values, snaps = SN.probe_targets(args.run, args.requests, args.lane)
        D.require_hierarchical(config, args.run)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    for label, path in snaps:
        params, known = SN.policy_params(path, config)
        D.emit({**label, "probe": "eval_trace", "layouts": args.layouts,
                **D.trace_greedy(params, config, values, n_layouts=args.layouts, known=known)}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
