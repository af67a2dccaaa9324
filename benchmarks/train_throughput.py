"""Trainer throughput against the bare network's ceiling (issue: learner and trainer).

For each algorithm prints one JSON line: feedback requests/s, acting micro-steps/s, gradient
samples/s and compile time (first chunk, apart), and in the same run the bare network's forward
throughput at the acting batch (worlds per lane) and its update throughput (forward + backward +
Adam on a plain loss) at the update batch: the ceilings.  ``act_ratio`` and ``update_ratio`` are
the trainer's fastest chunk over the ceilings' fastest window (targets: >= 0.7 each);
``mean_act_ratio`` and ``mean_update_ratio`` use its mean over all chunks instead.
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
from ceil_jax import driver as DR


def bare_ceilings(n_worlds, batch, lanes, repeats, net):
    """Samples/s of the bare forward at [lanes x n_worlds] and update at [lanes x batch] of ``net``."""
    params = jax.vmap(lambda k: N.init_params(k, net))(jax.random.split(jax.random.PRNGKey(0), lanes))
    one = lambda p, l: jax.tree.map(lambda x: x[l], p)  # noqa: E731

    def inputs(b, k):
        g = (jax.random.uniform(jax.random.PRNGKey(k), (lanes, b, 10, 10, 16)) < 0.1).astype(jnp.uint8)
        return g, jnp.zeros((lanes, b, 19), jnp.uint8), jnp.zeros((lanes, b), jnp.int32)

    @jax.jit
    def fwd(p, g, i, t):
        return [N.apply(one(p, l), g[l], i[l], t[l], net) for l in range(lanes)]

    adam = optax.adam(1e-4)

    def loss(p, g, i, t):
        out = [N.apply(one(p, l), g[l], i[l], t[l], net) for l in range(lanes)]
        return sum(jnp.mean(q ** 2) + jnp.mean(s ** 2) for q, s in out)

    def upd(p, o, g, i, t):
        gr = jax.grad(loss)(p, g, i, t)
        u, o = adam.update(gr, o, p)
        return optax.apply_updates(p, u), o

    upd = jax.jit(upd, donate_argnums=(0, 1))  # in place, as the trainer's update

    g, i, t = inputs(n_worlds, 1)
    jax.block_until_ready(fwd(params, g, i, t))

    def fwd_window():
        t0 = time.perf_counter()
        for _ in range(repeats * 8):
            out = fwd(params, g, i, t)
        jax.block_until_ready(out)
        return repeats * 8 * n_worlds * lanes / (time.perf_counter() - t0)

    state = {"p": jax.tree.map(jnp.copy, params)}
    state["o"] = adam.init(state["p"])
    ug, ui, ut = inputs(batch, 2)
    state["p"], state["o"] = upd(state["p"], state["o"], ug, ui, ut)
    jax.block_until_ready(state["p"])

    def upd_window():
        t0 = time.perf_counter()
        for _ in range(repeats):
            state["p"], state["o"] = upd(state["p"], state["o"], ug, ui, ut)
        jax.block_until_ready(state["p"])
        return repeats * batch * lanes / (time.perf_counter() - t0)

    # the fastest of three timing windows each (the machines are shared and noisy)
    fwd_rate = max(fwd_window() for _ in range(3))
    upd_rate = max(upd_window() for _ in range(3))
    return fwd_rate, upd_rate


def measure(algo, args):
    cfg = Config(algo=algo, n_worlds=args.worlds, chunk=args.chunk, batch_size=args.batch, seeds=args.seeds,
                 replay_capacity=args.replay, learning_starts=1, replay_ratio=args.ratio, preset=args.preset)
    run = DR.Run(cfg, jax.random.PRNGKey(0))
    tr, lanes = run.trainer, run.lanes
    active = jnp.ones(lanes, bool)
    limit = jnp.full(lanes, 2 ** 31 - 1, jnp.int32)  # no request budget: the chunks are timed whole
    eps = run.frl_eps()[:, None]
    beta = jnp.asarray(run.beta())
    t0 = time.perf_counter()
    run.learner, _ = tr.act(run.learner, run.values, eps, beta, active, limit)
    jax.block_until_ready(run.learner.proto.requests)
    compile_act = time.perf_counter() - t0
    t0 = time.perf_counter()
    run.learner, _ = tr.update(run.learner, run.values, active)
    jax.block_until_ready(run.learner.params)
    compile_update = time.perf_counter() - t0
    act_t, upd_t = [], []
    req0 = int(np.asarray(run.learner.proto.requests).sum())
    n_upd = 0
    for _ in range(args.chunks):
        t0 = time.perf_counter()
        run.learner, _ = tr.act(run.learner, run.values, eps, beta, active, limit)
        jax.block_until_ready(run.learner.proto.requests)
        act_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        for _ in range(run.updates_per_chunk):
            run.learner, _ = tr.update(run.learner, run.values, active)
            n_upd += 1
        jax.block_until_ready(run.learner.params)
        upd_t.append(time.perf_counter() - t0)
    act_s, upd_s = sum(act_t), sum(upd_t)
    micro = args.chunks * cfg.chunk * cfg.n_worlds * lanes
    requests = int(np.asarray(run.learner.proto.requests).sum()) - req0
    grad_samples = n_upd * cfg.batch_size * lanes
    return {"algo": algo, "lanes": lanes, "worlds": cfg.n_worlds, "batch": cfg.batch_size,
            "replay_ratio": cfg.replay_ratio, "updates_per_chunk": run.updates_per_chunk,
            "requests_per_s": requests / (act_s + upd_s), "micro_steps_per_s": micro / (act_s + upd_s),
            "acting_micro_steps_per_s": micro / act_s, "gradient_samples_per_s": grad_samples / upd_s,
            "compile_act_s": compile_act, "compile_update_s": compile_update,
            # the fastest chunk, the same statistic as the ceilings' fastest window
            "best_chunk_acting_micro_steps_per_s": cfg.chunk * cfg.n_worlds * lanes / min(act_t),
            "best_chunk_gradient_samples_per_s": run.updates_per_chunk * cfg.batch_size * lanes / min(upd_t)}


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--algos", default="ceil,ahil,hil,fil,frl")
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--ratio", type=float, default=2.0)
    ap.add_argument("--preset", default="paper", help="the network and options of this preset (SPEC 6b)")
    ap.add_argument("--replay", type=int, default=100_000)
    ap.add_argument("--chunks", type=int, default=6)
    args = ap.parse_args()
    # The ceilings are measured before and after the trainer, each as the fastest of three
    # windows, and the higher of each pair is used; the trainer's ratios compare its fastest
    # chunk with them (the same statistic), and the mean_* ratios its mean over all chunks.
    c = Config(preset=args.preset)
    net = N.for_config(c)
    fwd, upd = bare_ceilings(args.worlds, args.batch, args.seeds, 10, net)
    rows = []
    for algo in args.algos.split(","):
        rows.append(measure(algo, args))
    fwd2, upd2 = bare_ceilings(args.worlds, args.batch, args.seeds, 10, net)
    fwd, upd = max(fwd, fwd2), max(upd, upd2)
    print(json.dumps({"benchmark": "train_throughput", "what": "bare_ceiling", "jax": jax.__version__,
                      "machine": platform.machine(), "cpus": os.cpu_count(), "forward_samples_per_s": fwd,
                      "update_samples_per_s": upd, "forward_batch": args.worlds, "update_batch": args.batch,
                      "lanes": args.seeds}), flush=True)
    for row in rows:
        row |= {"benchmark": "train_throughput", "act_ratio": row["best_chunk_acting_micro_steps_per_s"] / fwd,
                "update_ratio": row["best_chunk_gradient_samples_per_s"] / upd,
                "mean_act_ratio": row["acting_micro_steps_per_s"] / fwd,
                "mean_update_ratio": row["gradient_samples_per_s"] / upd, "bare_forward": fwd, "bare_update": upd}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
