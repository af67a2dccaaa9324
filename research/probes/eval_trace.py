"""Where test-time evaluation fails: runs the greedy test-time evaluation (SPEC 4: [do] at the
root, the learner's own decisions, no exploration) of a Q-network on unseen layouts, asks the
oracle at every decision what the top-down teacher would have accepted, and summarises how the
episodes went.  Imported by ``--trace`` of ``learning_curve.py``, ``expert_cloning.py`` and ``margin_probe.py``; returns one dict (a JSON line).

Run alone, it traces the evaluated snapshots of a run folder (``checkpoints/evals``, written by
``experiments/run.py``) at the named request counts, one JSON line each, appended to --out:

    python research/probes/eval_trace.py runs/scratch_hil_beta_decay_s0 210944 390144 --layouts 50
"""
from __future__ import annotations

import argparse
import collections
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
from ceil_jax import snapshots as SN  # noqa: E402
from ceil_jax import tasks as T  # noqa: E402
from ceil_jax import teachers as TE  # noqa: E402
from ceil_jax import trees  # noqa: E402
from ceil_jax import world as W  # noqa: E402

_REVERSE = {P.PRIM0 + 0: P.PRIM0 + 1, P.PRIM0 + 1: P.PRIM0 + 0, P.PRIM0 + 2: P.PRIM0 + 3, P.PRIM0 + 3: P.PRIM0 + 2}


def trace_greedy(params, config: Config, n_layouts: int = 100, max_decisions: int | None = None, known=None) -> dict:
    """Greedy evaluation of ``params`` (hierarchical learners, no gate) on the first ``n_layouts``
    evaluation layouts.  Returns success rate, the share of decisions the teacher would accept,
    the share of episodes that ran into the primitive cap, the share of moves that undo the
    previous move, the share of the decisions taken with the main task on top that are primitives
    (a flat walk under the main task instead of a push of its subtasks), and the most frequent
    wrong (intention, decision) pairs.  ``known``: the learner's known set ([N_TASKS] bool; default
    the configuration's initial one).
    """
    proto = P.make(config)
    net = N.for_config(config)
    n = n_layouts
    keys = EV.eval_keys(config.eval_seed, n)
    worlds = jax.vmap(W.reset, in_axes=(0, None, None))(keys, config.task_id, config.layout_params)
    conv = jax.vmap(proto.new_conversation)(worlds)
    conv = conv.replace(executing=jnp.ones(n, bool), exec_depth=jnp.ones(n, jnp.int32))
    known = proto.init(jax.random.PRNGKey(0)).known if known is None else jnp.asarray(known, bool)  # the learner's known set
    values = config.values()

    @jax.jit
    def step(c, key):
        legal = jax.vmap(proto.legal_one, in_axes=(0, None))(c, known)
        top, base = jax.vmap(CV.top)(c)
        q, _ = N.apply(params, jax.vmap(W.planes)(c.world.cells, c.world.agent), c.world.inventory, top, net)
        u = jnp.argmax(jnp.where(legal & (jnp.arange(P.N_DECISIONS) != P.DO), q, -jnp.inf), axis=1).astype(jnp.int32)
        correct = jax.vmap(TE.judge)(c.world, top, base, u).correct
        a = jax.vmap(proto.advance, in_axes=(0, 0, None, 0, None, None, None))(
            c, u, jnp.array(False), jax.random.split(key, n), known, jnp.zeros(T.N_TASKS), values)
        return a.conv, a.episode_end, u, top, correct, c.depth

    done = np.zeros(n, bool)
    decisions = correct_n = moves = reversals = 0
    last_move = np.full(n, -1)
    wrong = collections.Counter()
    at_root = root_primitives = 0
    key = jax.random.PRNGKey(config.eval_seed)
    for _ in range(max_decisions or proto.decision_cap + 1):
        key, k = jax.random.split(key)
        c2, end, u, top, correct, depth = step(conv, k)
        u, top, correct, end, depth = map(np.asarray, (u, top, correct, end, depth))
        live = ~done
        root = live & (depth == 1)
        at_root += int(root.sum())
        root_primitives += int((root & (u >= P.PRIM0) & (u < P.DO)).sum())
        decisions += int(live.sum())
        correct_n += int((correct & live).sum())
        for b in np.flatnonzero(live & ~correct):
            wrong[(T.NAMES[top[b]], P.DECISION_NAMES[u[b]])] += 1
        is_move = live & (u >= P.PRIM0) & (u < P.PRIM0 + 4)
        moves += int(is_move.sum())
        reversals += int(sum(_REVERSE[int(u[b])] == last_move[b] for b in np.flatnonzero(is_move)))
        last_move = np.where(is_move, u, np.where(live & (u >= P.PRIM0) & (u < P.DO), -1, last_move))
        conv = trees.where(jnp.asarray(done), conv, c2)  # finished episodes stay as they ended
        done |= end
        if done.all():
            break
    success = np.asarray(jax.vmap(W.success)(conv.world))
    steps = np.asarray(conv.world.steps)
    return {"trace_success": float(success.mean()), "decisions_accepted_by_teacher": round(correct_n / max(decisions, 1), 4),
            "episodes_at_primitive_cap": float(np.mean(steps >= proto.episode_cap)),
            "moves_undoing_previous_move": round(reversals / max(moves, 1), 4),
            "root_decisions": at_root, "root_primitive_share": round(root_primitives / max(at_root, 1), 4),
            "top_wrong": [[i, d, c] for (i, d), c in wrong.most_common(8)]}


def snapshot(run: str, entry: dict, config: Config):
    """(Q-network parameters, known set) of one snapshot entry of ``run`` (``snapshots.entries``)."""
    arrays, _ = SN.read(os.path.join(run, SN.FOLDER, entry["file"]))
    tmpl = N.init_params(jax.random.PRNGKey(0), N.for_config(config))
    flat, treedef = jax.tree_util.tree_flatten_with_path(tmpl)
    params = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(arrays["params/" + jax.tree_util.keystr(p)]) for p, _ in flat])
    return params, arrays["known"]


def trace(run: str, entry: dict, config: Config, n_layouts: int) -> dict:
    params, known = snapshot(run, entry, config)
    return trace_greedy(params, config, n_layouts=n_layouts, known=known)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Trace the greedy evaluation of a run folder's evaluated snapshots.")
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals)")
    ap.add_argument("requests", nargs="+", type=int, help="request counts of its snapshots (see checkpoints/evals/index.jsonl)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=100, help="the first N evaluation layouts (default 100)")
    ap.add_argument("--out", default="research/results/probes/eval_trace.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    try:
        with open(os.path.join(args.run, "config.json")) as f:
            config = Config(**json.load(f)["config"])
        es = {(e["lane"], e["requests"]): e for e in SN.entries(args.run)}
    except (OSError, ValueError, KeyError, TypeError, SN.SnapshotError) as e:
        print(f"error: {args.run}: {e}", file=sys.stderr)
        return 2
    missing = [r for r in args.requests if (args.lane, r) not in es]
    if missing:
        have = sorted(r for (lane, r) in es if lane == args.lane)
        print(f"error: {args.run} lane {args.lane} has no snapshot at {missing}; it has {have}", file=sys.stderr)
        return 2
    if config.algo not in ("ceil", "ahil", "hil"):
        print(f"error: the trace is for the hierarchical learners (ceil, ahil, hil), {args.run} is {config.algo}", file=sys.stderr)
        return 2
    for r in args.requests:
        e = es[(args.lane, r)]
        line = {"run": os.path.basename(os.path.normpath(args.run)), "probe": "eval_trace", "lane": args.lane, "requests": r,
                "eval_success": e["eval_success"], "layouts": args.layouts,
                **trace(args.run, e, config, args.layouts)}
        print(json.dumps(line), flush=True)
        with open(args.out, "a") as f:
            f.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
