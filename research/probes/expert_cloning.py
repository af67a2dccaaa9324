"""Diagnostic: can the learner's network and update learn bake_pork from expert data alone?

Fills a hil learner's replay with the oracle talker's conversations (every decision correct, so
every label is the top-down teacher's answer), then runs hil's update (max-margin only) on it.
After every block of updates it reports, on held-out expert records, how often the greedy choice
equals the teacher's label (separately for the four moves and for everything else: pushes,
PICKUP/USE, [done]), and the success rate of the usual test-time evaluation on unseen layouts.
This separates "the network, update and evaluation can learn the task" from "DAgger on the
learner's own states is slow".  Prints one JSON line per evaluation.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from ceil_jax import Config
from ceil_jax import diagnostics as D
from ceil_jax import driver as DR
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import training as TR
from ceil_jax import world as W


def label_accuracy(params, recs):
    """(move accuracy, other accuracy) of the greedy legal non-[do] choice against the labels."""
    q, _ = N.apply(params, jax.vmap(W.planes)(recs.cells, recs.agent.astype(jnp.int32)), recs.inventory,
                   recs.intention)
    q = jnp.where(recs.legal & (jnp.arange(P.N_DECISIONS) != P.DO), q, -1e9)
    ok = jnp.argmax(q, axis=1) == recs.label
    move = (recs.label >= P.PRIM0) & (recs.label < P.PRIM0 + 4)
    lab = recs.has_label & (recs.kind == RB.TRANSITION)
    return (jnp.sum(ok & move & lab) / jnp.sum(move & lab), jnp.sum(ok & ~move & lab) / jnp.sum(~move & lab))


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--records", type=int, default=200_000, help="expert micro-steps in the replay")
    ap.add_argument("--held-out", type=int, default=8_000, help="held-out expert micro-steps for label accuracy")
    ap.add_argument("--updates", type=int, default=4000)
    ap.add_argument("--eval-every", type=int, default=500)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0, help="key of the network initialisation")
    ap.add_argument("--trace", action="store_true", help="after the last update, trace the greedy evaluation")
    args = ap.parse_args()
    # the paper network (SPEC 6): what this diagnostic measured (README "Results")
    cfg = Config(algo="hil", preset="paper", n_worlds=256, batch_size=args.batch, replay_capacity=args.records,
                 eval_layouts=100)
    tr = TR.make_train(cfg, 1)
    lane_values = cfg.values(lr=args.lr)
    values = TR.stack_values([lane_values])
    learner = tr.init(DR.Run.lane_keys(jax.random.PRNGKey(args.seed), 1))
    proto = tr.proto
    ps = jax.tree.map(lambda x: x[0], learner.proto)
    rep, ps, _ = D.expert_replay(proto, cfg, lane_values, ps, jax.random.PRNGKey(1), args.records)
    held, _, _ = D.expert_replay(proto, cfg, lane_values, ps, jax.random.PRNGKey(2), args.held_out)
    held = jax.tree.map(lambda x: x[:int(held.size[0])], held.records)
    rep = RB.insert(RB.init(cfg.replay_segments), jax.tree.map(lambda x: x[:int(rep.size[0])], rep.records))
    learner = learner.replace(replay=jax.tree.map(lambda x: x[None], rep))
    accuracy = jax.jit(label_accuracy)
    active = jnp.ones(1, bool)
    t0 = time.perf_counter()
    for i in range(args.updates + 1):
        if i % args.eval_every == 0:
            rate = tr.evaluate(learner, values, 0).rate
            move_acc, other_acc = accuracy(jax.tree.map(lambda x: x[0], learner.params), held)
            print(json.dumps({"benchmark": "expert_cloning", "lr": args.lr, "batch": args.batch, "seed": args.seed, "updates": i,
                              "gradient_samples": i * cfg.batch_size, "expert_records": int(RB.total(rep)),
                              "held_out_move_accuracy": round(float(move_acc), 4),
                              "held_out_other_accuracy": round(float(other_acc), 4),
                              "eval_success": rate, "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)
        if i < args.updates:
            learner, _ = tr.update(learner, values, active)
            if (i + 1) % cfg.target_every == 0:
                learner = tr.sync_target(learner, active)
    if args.trace:
        summary = D.trace_greedy(jax.tree.map(lambda x: x[0], learner.params), cfg, lane_values, cfg.eval_layouts)
        print(json.dumps({"benchmark": "expert_cloning_trace", "updates": args.updates, **summary}), flush=True)


if __name__ == "__main__":
    main()
