"""How well does a learner trained by the real trainer walk, and is its encoder alive?

Trains one learner of ``--algo`` on bake_pork (top-down teacher, the algorithm's paper learning
rate unless ``--lr``) and, every ``--every`` updates, prints one JSON line with the navigation
probe's measures on its fixed held-out states (``navigation_probe.py``, ``diagnostics.navigation_samples``: fresh layouts, a random
intention of the bake_pork tree, empty inventory, the four moves legal): how often the greedy
move is the oracle's label, how often it is on some shortest path, and how many of the
encoder's 64 last-layer channels are active anywhere (``network.encoder_alive``).  So the live
learner's walking can be compared with what the network reaches on perfect data.
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import Config
from ceil_jax import config as C
from ceil_jax import diagnostics as D
from ceil_jax import driver as DR
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import tasks as T


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--algo", default="hil")
    ap.add_argument("--budget", type=int, default=48_000)
    ap.add_argument("--ratio", type=float, default=8.0, help="gradient samples per micro-step")
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--every", type=int, default=1000, help="updates between measurements")
    ap.add_argument("--held-out", type=int, default=4000)
    a = ap.parse_args()
    cfg = Config(algo=a.algo, budget=a.budget, seeds=1, n_worlds=32, chunk=32, replay_ratio=a.ratio,
                 eval_every=a.budget, eval_layouts=20, replay_capacity=200_000)
    values = cfg.values() if a.lr is None else cfg.values(lr=a.lr)
    intentions = np.array([T.index(n) for n in C.DEFAULT_KNOWN[:10]], np.int32)
    cells, agent, intent, act = D.navigation_samples(jax.random.PRNGKey(11), a.held_out, intentions, T.index("bake_pork"))
    good = D.shortest_moves(cells, agent, intent)
    grid = N.planes_batch(jnp.asarray(cells), jnp.asarray(agent))
    inv = jnp.zeros((grid.shape[0], 19), jnp.uint8)
    net = N.for_config(cfg)

    @jax.jit
    def measure(params):
        q = net.apply({"params": params}, grid, inv, jnp.asarray(intent))[0][:, P.PRIM0:P.PRIM0 + 4]
        choice = jnp.argmax(q, axis=1)
        return (jnp.mean(choice == jnp.asarray(act)), jnp.mean(jnp.take_along_axis(jnp.asarray(good), choice[:, None], 1)),
                N.encoder_alive(params, grid, inv, jnp.asarray(intent), net))

    run = DR.Run(cfg, jax.random.PRNGKey(0), values)
    t0, last = time.perf_counter(), -1

    def report(tag=None):
        acc, short, alive = measure(jax.tree.map(lambda x: x[0], run.learner.params))
        print(json.dumps({"benchmark": "live_navigation", "algo": a.algo, "lr": float(values.lr), "ratio": a.ratio,
                          "updates": run.counters["updates"], "requests": int(run.requests()[0]),
                          "move_accuracy": round(float(acc), 4), "shortest_path_moves": round(float(short), 4),
                          "encoder_channels_alive": int(alive), "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)

    report()
    while not run.finished():
        run.step()
        if run.counters["updates"] // a.every != last:
            last = run.counters["updates"] // a.every
            report()
    report()


if __name__ == "__main__":
    main()
