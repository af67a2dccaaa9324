"""Where a greedy policy loops: runs the test-time evaluation (as ``eval_trace.py``) of one
evaluated snapshot of a run folder on the first --layouts unseen layouts and, for each layout,
finds the first decision after which the same decision in the same state would follow (the
state is unchanged, so a greedy policy repeats it until the cap: a PICKUP with nothing to pick
up, a move into a wall).  It prints that state (intention, inventory, agent) and the top legal
Q-values there of this snapshot and of the --compare snapshots, one JSON line per layout,
appended to --out:

    python research/probes/greedy_loop.py runs/scratch_perf_ceil_s0 600000 --compare 570059 --layouts 8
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
from ceil_jax import conversation as CV  # noqa: E402
from ceil_jax import evaluation as EV  # noqa: E402
from ceil_jax import network as N  # noqa: E402
from ceil_jax import protocol as P  # noqa: E402
from ceil_jax import rules as R  # noqa: E402
from ceil_jax import snapshots as SN  # noqa: E402
from ceil_jax import tasks as T  # noqa: E402
from ceil_jax import teachers as TE  # noqa: E402
from ceil_jax import world as W  # noqa: E402
from research.probes.eval_trace import snapshot  # noqa: E402


def loops(run: str, config: Config, entries: dict, requests: int, compare: list[int], n: int, top_k: int = 4) -> list[dict]:
    """One dict per layout: where the greedy policy of snapshot ``requests`` first repeats a
    decision in an unchanged state (None fields where it never does), with the top ``top_k``
    legal Q-values there under this snapshot and each of ``compare``."""
    proto, net = P.make(config), N.for_config(config)
    params, known = snapshot(run, entries[requests], config)
    others = {r: snapshot(run, entries[r], config)[0] for r in compare}
    known = jnp.asarray(known, bool)
    keys = EV.eval_keys(config.eval_seed, n)
    worlds = jax.vmap(W.reset, in_axes=(0, None, None))(keys, config.task_id, config.layout_params)
    conv = jax.vmap(proto.new_conversation)(worlds)
    conv = conv.replace(executing=jnp.ones(n, bool), exec_depth=jnp.ones(n, jnp.int32))
    values = config.values()

    def q_of(p, c):
        top, _ = jax.vmap(CV.top)(c)
        return N.apply(p, jax.vmap(W.planes)(c.world.cells, c.world.agent), c.world.inventory, top, net)[0]

    @jax.jit
    def step(c, key):
        legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
        top, base = jax.vmap(CV.top)(c)
        q = q_of(params, c)
        u = jnp.argmax(jnp.where(legal & (jnp.arange(P.N_DECISIONS) != P.DO), q, -jnp.inf), axis=1).astype(jnp.int32)
        correct = jax.vmap(TE.judge)(c.world, top, base, u).correct
        a = jax.vmap(proto.advance, in_axes=(0, 0, None, 0, None, None, None))(
            c, u, jnp.array(False), jax.random.split(key, n), known, jnp.zeros(T.N_TASKS), values)
        return a.conv, a.episode_end, u, top, correct, legal, _unchanged(c, a.conv)

    found: dict[int, dict] = {}
    done = np.zeros(n, bool)
    key = jax.random.PRNGKey(config.eval_seed)
    for t in range(proto.decision_cap + 1):
        key, k = jax.random.split(key)
        c2, end, u, top, correct, legal, same = step(conv, k)
        u, top, correct, legal, same, end = map(np.asarray, (u, top, correct, legal, same, end))
        for b in np.flatnonzero(~done & same):
            if b in found:
                continue
            one = jax.tree.map(lambda x: x[b:b + 1], conv)
            lg = legal[b] & (np.arange(P.N_DECISIONS) != P.DO)

            def best(p):
                q = np.asarray(q_of(p, one)[0])
                return [[P.DECISION_NAMES[i], round(float(q[i]), 3)] for i in np.argsort(-np.where(lg, q, -np.inf))[:top_k]]
            inv = np.asarray(one.world.inventory[0])
            found[int(b)] = {"layout": int(b), "decision_index": t, "intention": T.NAMES[top[b]],
                             "decision": P.DECISION_NAMES[u[b]], "teacher_accepts": bool(correct[b]),
                             "inventory": {R.ITEMS[i]: int(inv[i]) for i in np.flatnonzero(inv)},
                             "agent": np.asarray(one.world.agent[0]).tolist(), f"q_top_{requests}": best(params),
                             **{f"q_top_{r}": best(p) for r, p in others.items()}}
        conv = jax.tree.map(lambda old, new: jnp.where(jnp.asarray(done).reshape((-1,) + (1,) * (old.ndim - 1)), old, new),
                            conv, c2)
        done |= end
        if done.all():
            break
    return [found.get(b, {"layout": b, "decision_index": None}) for b in range(n)]


def _unchanged(c, c2):
    """[B] bool: the conversation is in the same state after the decision (world and stack)."""
    flat = lambda x: jnp.concatenate([jnp.reshape(v, (v.shape[0], -1)).astype(jnp.int32)  # noqa: E731
                                      for v in jax.tree.leaves((x.world.cells, x.world.agent, x.world.inventory,
                                                                x.stack_task, x.depth))], axis=1)
    return jnp.all(flat(c) == flat(c2), axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Where a run folder's greedy snapshot first repeats a decision in an unchanged state.")
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals)")
    ap.add_argument("requests", type=int, help="the request count of the snapshot to trace")
    ap.add_argument("--compare", type=int, nargs="*", default=[], help="snapshots whose Q-values to show at the same states")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=8)
    ap.add_argument("--out", default="research/results/probes/greedy_loop.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    try:
        with open(os.path.join(args.run, "config.json")) as f:
            config = Config(**json.load(f)["config"])
        es = {e["requests"]: e for e in SN.entries(args.run) if e["lane"] == args.lane}
    except (OSError, ValueError, KeyError, TypeError, SN.SnapshotError) as e:
        print(f"error: {args.run}: {e}", file=sys.stderr)
        return 2
    missing = [r for r in [args.requests, *args.compare] if r not in es]
    if missing:
        print(f"error: {args.run} lane {args.lane} has no snapshot at {missing}; it has {sorted(es)}", file=sys.stderr)
        return 2
    if config.algo not in ("ceil", "ahil", "hil"):
        print(f"error: the probe is for the hierarchical learners (ceil, ahil, hil), {args.run} is {config.algo}", file=sys.stderr)
        return 2
    for line in loops(args.run, config, es, args.requests, args.compare, args.layouts):
        line = {"run": os.path.basename(os.path.normpath(args.run)), "probe": "greedy_loop", "lane": args.lane,
                "requests": args.requests, "eval_success": es[args.requests]["eval_success"], **line}
        print(json.dumps(line), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
