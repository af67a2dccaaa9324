"""Where a greedy policy loops: runs the test-time evaluation (as ``eval_trace.py``:
``diagnostics.greedy_step`` from ``diagnostics.evaluation_start``) of one evaluated snapshot of a
run folder on the first --layouts unseen layouts and, for each layout, finds the first decision
after which the same decision in the same state would follow (the state is unchanged, so a
greedy policy repeats it until the cap: a PICKUP with nothing to pick up, a move into a wall).
It prints that state (intention, inventory, agent) and the top legal Q-values there of this
snapshot and of the --compare snapshots, one JSON line per layout, appended to --out:

    python research/probes/greedy_loop.py runs/scratch_perf_ceil_s0 600000 --compare 570059 --layouts 8
"""
from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import conversation as CV
from ceil_jax import diagnostics as D
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import rules as R
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T
from ceil_jax import trees
from ceil_jax import world as W


def loops(config, values, named: dict, known, n: int, top_k: int = 4) -> list[dict]:
    """One dict per layout: where the greedy policy of the first of ``named`` ({name: Q-network
    parameters}; known set ``known``) first repeats a decision in an unchanged state (None fields
    where it never does), with the top ``top_k`` legal Q-values there under each of ``named``
    ("q_top_<name>")."""
    proto, net = P.make(config), N.for_config(config)
    params = next(iter(named.values()))
    conv = D.evaluation_start(proto, n)
    greedy = D.greedy_step(proto, params, known, values)

    @jax.jit
    def step(c, key):
        c2, end, u, top, correct, legal = greedy(c, key)
        return c2, end, u, top, correct, legal, _unchanged(c, c2)

    def q_of(p, c):
        top, _ = jax.vmap(CV.top)(c)
        return N.apply(p, jax.vmap(W.planes)(c.world.cells, c.world.agent), c.world.inventory, top, net)[0]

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
                q = np.asarray(N.split_q(q_of(p, one))[0][0])  # Q's own values (jcom='head': not Q_com's)
                return [[P.DECISION_NAMES[i], round(float(q[i]), 3)] for i in np.argsort(-np.where(lg, q, -np.inf))[:top_k]]
            inv = np.asarray(one.world.inventory[0])
            found[int(b)] = {"layout": int(b), "decision_index": t, "intention": T.NAMES[top[b]],
                             "decision": P.DECISION_NAMES[u[b]], "teacher_accepts": bool(correct[b]),
                             "inventory": {R.ITEMS[i]: int(inv[i]) for i in np.flatnonzero(inv)},
                             "agent": np.asarray(one.world.agent[0]).tolist(), **{f"q_top_{name}": best(p) for name, p in named.items()}}
        conv = trees.where(jnp.asarray(done), conv, c2)  # finished episodes stay as they ended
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
        config, values, snaps = SN.probe_targets(args.run, [args.requests, *args.compare], args.lane)
        D.require_hierarchical(config, args.run)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    known = SN.policy_params(snaps[0][1], config)[1]
    named = {str(label["requests"]): SN.policy_params(path, config)[0] for label, path in snaps}
    for line in loops(config, values, named, known, args.layouts):
        D.emit({**snaps[0][0], "probe": "greedy_loop", **line}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
