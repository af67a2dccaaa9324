"""Does a snapshot tell the moves apart under one intention?  At the start states of the first
--layouts unseen evaluation layouts (nothing held), with --intention on top of the stack, scores
the Q-values of a run folder's evaluated snapshots (or a policy file's) over the four moves: their spread (max - min),
how often the greedy move is one the teacher accepts (a move towards the intention's target,
``teachers.judge``), and how many of the encoder's 64 last-layer channels are active
(``network.encoder_alive``).  One JSON line per snapshot, appended to --out:

    python research/probes/flat_q.py runs/scratch_perf_hil_s3 600000 --intention get_stone
"""
from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import Config
from ceil_jax import diagnostics as D
from ceil_jax import evaluation as EV
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T
from ceil_jax import teachers as TE
from ceil_jax import world as W

MOVES = [P.DECISION_NAMES.index(m) for m in ("UP", "DOWN", "LEFT", "RIGHT")]


def score(params, net, config: Config, intention: int, n: int) -> dict:
    """The moves' Q-values under ``intention`` at the start states of the first ``n`` evaluation
    layouts: their spread (max - min) mean and max, their mean, the share where the greedy move
    is one the teacher accepts, and the encoder's active last-layer channels."""
    keys = EV.eval_keys(config.eval_seed, n)
    worlds = jax.vmap(W.reset, in_axes=(0, None, None))(keys, config.task_id, config.layout_params)
    grid = jax.vmap(W.planes)(worlds.cells, worlds.agent)
    top = jnp.full((n,), intention, jnp.int32)
    q = N.apply(params, grid, worlds.inventory, top, net)[0][:, jnp.asarray(MOVES)]  # [n, 4]
    greedy = jnp.asarray(MOVES)[jnp.argmax(q, axis=1)]
    base = jnp.zeros((n,), jnp.int32)  # nothing held at the start: the intention's product count is 0
    accepted = jax.vmap(TE.judge)(worlds, top, base, greedy).correct
    spread = np.asarray(q.max(axis=1) - q.min(axis=1))
    return {"moves_q_spread_mean": round(float(spread.mean()), 4), "moves_q_spread_max": round(float(spread.max()), 4),
            "moves_q_mean": round(float(q.mean()), 4), "greedy_move_accepted": round(float(np.asarray(accepted).mean()), 3),
            "encoder_alive": int(N.encoder_alive(params, grid, worlds.inventory, top, net))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--intention", default="get_stone", help=f"one of {', '.join(T.NAMES)}")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--out", default="research/results/probes/flat_q.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    if args.intention not in T.NAMES:
        print(f"error: --intention {args.intention!r} is not a task; one of {', '.join(T.NAMES)}", file=sys.stderr)
        return 2
    try:
        config, _, snaps = SN.probe_targets(args.run, args.requests, args.lane)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    net = N.for_config(config)
    for label, path in snaps:
        params, _ = SN.policy_params(path, config)
        D.emit({**label, "probe": "flat_q", "intention": args.intention, "layouts": args.layouts,
                **score(params, net, config, T.index(args.intention), args.layouts)}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
