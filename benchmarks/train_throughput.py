"""Trainer throughput against the bare network's ceiling (issue: learner and trainer).

For each algorithm prints one JSON line: feedback requests/s, acting micro-steps/s, gradient
samples/s and compile time (first chunk, apart), and in the same run the bare network's forward
throughput at the acting batch (worlds per lane) and its update throughput (forward + backward +
Adam on a plain loss) at the update batch: the ceilings.  ``act_ratio`` and ``update_ratio`` are
the trainer's figures over those ceilings (targets: >= 0.7 each).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ceil_jax import Config
from ceil_jax import network as N
from ceil_jax import training as TR


def bare_ceilings(n_worlds, batch, lanes, repeats):
    """Samples/s of the bare forward at [lanes x n_worlds] and update at [lanes x batch]."""
    params = jax.vmap(N.init_params)(jax.random.split(jax.random.PRNGKey(0), lanes))
    one = lambda p, l: jax.tree.map(lambda x: x[l], p)  # noqa: E731

    def inputs(b, k):
        g = (jax.random.uniform(jax.random.PRNGKey(k), (lanes, b, 10, 10, 16)) < 0.1).astype(jnp.uint8)
        return g, jnp.zeros((lanes, b, 19), jnp.uint8), jnp.zeros((lanes, b), jnp.int32)

    @jax.jit
    def fwd(p, g, i, t):
        return [N.apply(one(p, l), g[l], i[l], t[l]) for l in range(lanes)]

    adam = optax.adam(1e-4)

    def loss(p, g, i, t):
        out = [N.apply(one(p, l), g[l], i[l], t[l]) for l in range(lanes)]
        return sum(jnp.mean(q ** 2) + jnp.mean(s ** 2) for q, s in out)

    @jax.jit
    def upd(p, o, g, i, t):
        gr = jax.grad(loss)(p, g, i, t)
        u, o = adam.update(gr, o, p)
        return optax.apply_updates(p, u), o

    def rate(f, args, n, b):
        jax.block_until_ready(f(*args))
        t0 = time.perf_counter()
        for _ in range(n):
            out = f(*args)
        jax.block_until_ready(out)
        return n * b * lanes / (time.perf_counter() - t0)

    fwd_rate = rate(fwd, (params,) + inputs(n_worlds, 1), repeats * 8, n_worlds)
    upd_rate = rate(upd, (params, adam.init(params)) + inputs(batch, 2), repeats, batch)
    return fwd_rate, upd_rate


def measure(algo, args):
    cfg = Config(algo=algo, n_worlds=args.worlds, chunk=args.chunk, batch_size=args.batch, seeds=args.seeds,
                 replay_capacity=args.replay, learning_starts=1, replay_ratio=args.ratio)
    run = TR.Run(cfg, jax.random.PRNGKey(0))
    tr, lanes = run.trainer, run.lanes
    active = jnp.ones(lanes, bool)
    eps = run.frl_eps()[:, None]
    t0 = time.perf_counter()
    run.learner, _ = tr.act(run.learner, run.values, eps, active)
    jax.block_until_ready(run.learner.proto.requests)
    compile_act = time.perf_counter() - t0
    t0 = time.perf_counter()
    run.learner, _ = tr.update(run.learner, run.values, active)
    jax.block_until_ready(run.learner.params)
    compile_update = time.perf_counter() - t0
    act_s = upd_s = 0.0
    req0 = int(np.asarray(run.learner.proto.requests).sum())
    n_upd = 0
    for _ in range(args.chunks):
        t0 = time.perf_counter()
        run.learner, _ = tr.act(run.learner, run.values, eps, active)
        jax.block_until_ready(run.learner.proto.requests)
        act_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(run.updates_per_chunk):
            run.learner, _ = tr.update(run.learner, run.values, active)
            n_upd += 1
        jax.block_until_ready(run.learner.params)
        upd_s += time.perf_counter() - t0
    micro = args.chunks * cfg.chunk * cfg.n_worlds * lanes
    requests = int(np.asarray(run.learner.proto.requests).sum()) - req0
    grad_samples = n_upd * cfg.batch_size * lanes
    return {"algo": algo, "lanes": lanes, "worlds": cfg.n_worlds, "batch": cfg.batch_size,
            "replay_ratio": cfg.replay_ratio, "updates_per_chunk": run.updates_per_chunk,
            "requests_per_s": requests / (act_s + upd_s), "micro_steps_per_s": micro / (act_s + upd_s),
            "acting_micro_steps_per_s": micro / act_s, "gradient_samples_per_s": grad_samples / upd_s,
            "compile_act_s": compile_act, "compile_update_s": compile_update}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--algos", default="ceil,ahil,hil,fil,frl")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--ratio", type=float, default=2.0)
    ap.add_argument("--replay", type=int, default=100_000)
    ap.add_argument("--chunks", type=int, default=6)
    args = ap.parse_args()
    # The ceilings are measured before and after the trainer; the higher of each pair is used,
    # so the ratios are conservative on a shared, noisy machine.
    fwd, upd = bare_ceilings(args.worlds, args.batch, args.seeds, 10)
    rows = []
    for algo in args.algos.split(","):
        rows.append(measure(algo, args))
    fwd2, upd2 = bare_ceilings(args.worlds, args.batch, args.seeds, 10)
    fwd, upd = max(fwd, fwd2), max(upd, upd2)
    print(json.dumps({"benchmark": "train_throughput", "what": "bare_ceiling", "jax": jax.__version__,
                      "machine": platform.machine(), "cpus": os.cpu_count(), "forward_samples_per_s": fwd,
                      "update_samples_per_s": upd, "forward_batch": args.worlds, "update_batch": args.batch,
                      "lanes": args.seeds}), flush=True)
    for row in rows:
        row |= {"benchmark": "train_throughput", "act_ratio": row["acting_micro_steps_per_s"] / fwd,
                "update_ratio": row["gradient_samples_per_s"] / upd, "bare_forward": fwd, "bare_update": upd}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
