"""Diagnostic: can the learner's network and update learn bake_pork from expert data alone?

Fills a hil learner's replay with the oracle talker's conversations (every decision correct, so
every label is the top-down teacher's answer), then runs hil's update (max-margin only) on it and
evaluates on the usual unseen layouts after every block of updates.  This separates "the network,
update and evaluation can learn the task" from "DAgger on the learner's own states is slow".
Prints one JSON line per evaluation.
"""
from __future__ import annotations

import argparse
import functools
import json
import time

import jax
import jax.numpy as jnp

from ceil_jax import Config
from ceil_jax import policies as Pol
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import training as TR


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--records", type=int, default=200_000, help="expert micro-steps in the replay")
    ap.add_argument("--updates", type=int, default=4000)
    ap.add_argument("--eval-every", type=int, default=500)
    ap.add_argument("--lr", type=float, default=1e-4)
    args = ap.parse_args()
    cfg = Config(algo="hil", n_worlds=256, batch_size=128, replay_capacity=args.records, eval_layouts=100)
    tr = TR.make_train(cfg, 1)
    values = TR.stack_values([cfg.values(lr=args.lr)])
    learner = tr.init(Run_keys := TR.Run.lane_keys(jax.random.PRNGKey(0), 1), values)
    del Run_keys
    proto = tr.proto
    roll = jax.jit(functools.partial(P.rollout, proto, Pol.oracle_talker(), None), static_argnums=(3,))
    insert = jax.jit(RB.insert_emission)
    ps = jax.tree.map(lambda x: x[0], learner.proto)
    rep = jax.tree.map(lambda x: x[0], learner.replay)
    k = jax.random.PRNGKey(1)
    while int(rep.size) < args.records:
        k, k1, k2 = jax.random.split(k, 3)
        ps, em = roll(ps, k1, cfg.values(), 64)
        ps = proto.refresh_bank(ps, k2)
        rep = insert(rep, em)
    learner = learner.replace(replay=jax.tree.map(lambda x: x[None], rep))
    active = jnp.ones(1, bool)
    t0 = time.perf_counter()
    for i in range(args.updates + 1):
        if i % args.eval_every == 0:
            rate, _ = tr.evaluate(learner, values, 0)
            print(json.dumps({"benchmark": "expert_cloning", "updates": i, "gradient_samples": i * cfg.batch_size,
                              "expert_records": int(rep.size), "eval_success": rate,
                              "wall_s": time.perf_counter() - t0}), flush=True)
        if i < args.updates:
            learner, terms = tr.update(learner, values, active)


if __name__ == "__main__":
    main()
