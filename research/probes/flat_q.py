"""Does a snapshot tell the moves apart under one intention?  At the start states of the first
--layouts unseen evaluation layouts (nothing held), with --intention on top of the stack, scores
the Q-values of a run folder's evaluated snapshots over the four moves: their spread (max - min),
how often the greedy move is one the teacher accepts (a move towards the intention's target,
``teachers.judge``), and how many of the encoder's 64 last-layer channels are active
(``network.encoder_alive``).  One JSON line per snapshot, appended to --out:

    python research/probes/flat_q.py runs/scratch_perf_hil_s3 600000 --intention get_stone
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository root

from ceil_jax import Config  # noqa: E402
from ceil_jax import evaluation as EV  # noqa: E402
from ceil_jax import network as N  # noqa: E402
from ceil_jax import protocol as P  # noqa: E402
from ceil_jax import tasks as T  # noqa: E402
from ceil_jax import teachers as TE  # noqa: E402
from ceil_jax import world as W  # noqa: E402
from ceil_jax import snapshots as SN  # noqa: E402
from research.probes.eval_trace import snapshot  # noqa: E402

MOVES = [P.DECISION_NAMES.index(m) for m in ("UP", "DOWN", "LEFT", "RIGHT")]


def score(params, net, config: Config, intention: int, n: int) -> dict:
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
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals)")
    ap.add_argument("requests", nargs="+", type=int, help="request counts of its snapshots (checkpoints/evals/index.jsonl)")
    ap.add_argument("--intention", default="get_stone", help=f"one of {', '.join(T.NAMES)}")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--out", default="research/results/probes/flat_q.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    if args.intention not in T.NAMES:
        print(f"error: --intention {args.intention!r} is not a task; one of {', '.join(T.NAMES)}", file=sys.stderr)
        return 2
    with open(os.path.join(args.run, "config.json")) as f:
        config = Config(**json.load(f)["config"])
    entries = {e["requests"]: e for e in SN.entries(args.run) if e["lane"] == args.lane}
    missing = [r for r in args.requests if r not in entries]
    if missing:
        print(f"error: no snapshot at {missing} in {args.run} (there: {sorted(entries)})", file=sys.stderr)
        return 2
    net = N.for_config(config)
    for r in args.requests:
        params, _ = snapshot(args.run, entries[r], config)
        line = {"run": os.path.basename(os.path.normpath(args.run)), "probe": "flat_q", "requests": r, "lane": args.lane,
                "eval_success": entries[r].get("eval_success"), "intention": args.intention, "layouts": args.layouts,
                **score(params, net, config, T.index(args.intention), args.layouts)}
        print(json.dumps(line))
        os.makedirs(os.path.dirname(args.out), exist_ok=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
