"""How well does the execution classifier know when the learner's own greedy policy completes an
intention (SPEC 7c)?  For each snapshot of a run folder (or a policy file): the greedy test-time
evaluation on the run's unseen layouts, with the classifier's mean estimate for the main task at
the start states against the greedy success from them, per task the mean estimate where the
greedy episodes pushed it against the share of those instances completed, and a reliability
table over every instance (per tenth of the estimate: instances, share completed).  One JSON line
per snapshot, appended to --out:

    python research/probes/calibration.py runs/proxy_coal_ceil 60000 120000 --lane 1
    python research/probes/calibration.py policies/ceil_performance.npz
"""
from __future__ import annotations

import argparse
import sys

import jax.numpy as jnp
import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T
from ceil_jax import training as TR


def summarise(ev) -> dict:
    """The calibration of one ``evaluation.Evaluation``."""
    est, won, n = ev.calibration
    tasks = {T.NAMES[i]: {"estimate": round(est[i] / n[i], 4), "success": round(won[i] / n[i], 4), "instances": int(n[i])}
             for i in np.flatnonzero(n)}
    count, completed = ev.reliability
    table = [{"estimate": f"{b / 10:.1f}-{(b + 1) / 10:.1f}", "instances": int(count[b]),
              "success": round(completed[b] / count[b], 4)} for b in range(len(count)) if count[b]]
    return {"success": ev.rate, "main_estimate": round(ev.main_estimate, 4), "tasks": tasks, "reliability": table}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("path", help="a run folder (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (their request counts)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--out", default="research/results/probes/calibration.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    try:
        config, values, snaps = SN.probe_targets(args.path, args.requests, args.lane)
    except (OSError, ValueError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    if config.algo not in ("ceil", "ahil"):
        print(f"error: {args.path} is {config.algo}, which has no execution classifier (ceil and ahil do)", file=sys.stderr)
        return 2
    evaluate, _ = TR._evaluation(TR.evaluation_config(config))
    for label, path in snaps:
        params, known = SN.policy_params(path, config)
        D.emit({**label, "probe": "calibration", **summarise(evaluate(params, values, jnp.asarray(known)))}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
