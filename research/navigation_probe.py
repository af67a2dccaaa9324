"""Probe: can the SPEC network learn to walk, from unlimited fresh labelled states?

Navigation is the skill that stays at chance in ``probes/expert_cloning.py`` and ``probes/margin_probe.py``.
This probe isolates it.  Each sample (``diagnostics.navigation_samples``) is a fresh ``train`` layout of the main task, with the
agent on a random free cell, a current intention drawn from ``--intentions`` and the inventory
empty.  Its label is the oracle's expert move for that intention's own step: the move to the
neighbour nearest (BFS) to an object of the target type, ties UP, DOWN, LEFT, RIGHT.  States
where the agent already stands on a target are dropped.  The legal set is the four moves, so
chance is 25%.  The Q-network of SPEC 6 is trained alone (Adam, ``--loss margin`` as in SPEC 6 or
softmax ``ce``).  Every ``--every`` updates one JSON line gives the held-out accuracy on a fixed
set of unseen layouts, how often the chosen move is on some shortest path (ties count as right),
the accuracy on as many training samples, and how many of the encoder's
64 last-layer channels are still active anywhere on the held-out states (``network.encoder_alive``).

``--intentions one``: always make_stick, whose target (the lumbershop) is unique in every
layout, so the label depends only on where the agent and one station are.
``--intentions tree``: the ten tasks of the bake_pork tree, each walking to its own target type
(several trees or stones may compete for "nearest").
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ceil_jax import config as C
from ceil_jax import diagnostics as D
from ceil_jax import losses as L
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import tasks as T


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--intentions", choices=("one", "tree"), default="tree")
    ap.add_argument("--loss", choices=("margin", "ce"), default="margin")
    ap.add_argument("--lr", type=float, default=None, help="(default: the default preset's hil rate)")
    ap.add_argument("--init", default="lecun_normal", choices=C.KERNEL_INITS)
    recipe = C.preset_fields("default", "hil")
    ap.add_argument("--intention-input", default=recipe["intention_input"], choices=C.INTENTION_INPUTS,
                    help="SPEC 6b: the intention only after the encoder (late, paper) or also as input planes (early)")
    ap.add_argument("--norm", default=recipe["norm"], choices=C.NORMS, help="SPEC 6b: LayerNorm before every ReLU")
    ap.add_argument("--updates", type=int, default=3000)
    ap.add_argument("--samples", type=int, default=200_000, help="training states (fresh layouts)")
    ap.add_argument("--held-out", type=int, default=8000)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--seed", type=int, default=2, help="key of the network initialisation")
    a = ap.parse_args()
    values = C.Config(algo="hil").values()  # the default preset's (the one home of defaults)
    lr = float(values.lr) if a.lr is None else a.lr
    task = T.index("bake_pork")
    names = ("make_stick",) if a.intentions == "one" else C.DEFAULT_KNOWN[:10]
    intentions = np.array([T.index(n) for n in names], np.int32)
    t0 = time.perf_counter()
    train = D.navigation_samples(jax.random.PRNGKey(10), a.samples, intentions, task)
    test = D.navigation_samples(jax.random.PRNGKey(11), a.held_out, intentions, task)
    seen = tuple(x[:len(test[0])] for x in train)
    good = jnp.asarray(D.shortest_moves(*test[:3]))
    data_s = time.perf_counter() - t0
    legal = jnp.zeros((P.N_DECISIONS,), bool).at[P.PRIM0:P.PRIM0 + 4].set(True)
    net = N.QNetwork(kernel_init=a.init, intention_input=a.intention_input, norm=a.norm)
    params = net.init(jax.random.PRNGKey(a.seed), *N.dummy_inputs())["params"]
    opt = optax.adam(lr)
    opt_state = opt.init(params)
    zero_inv = jnp.zeros((1, 19), jnp.uint8)

    def q_moves(p, cells, agent, intent):
        g = N.planes_batch(cells, agent)
        q = net.apply({"params": p}, g, jnp.broadcast_to(zero_inv, (g.shape[0], 19)), intent)[0]
        return q

    def loss(p, cells, agent, intent, act):
        q = q_moves(p, cells, agent, intent)
        label = act + P.PRIM0
        if a.loss == "margin":
            return jnp.mean(L.margins(q, label, jnp.broadcast_to(legal, q.shape), values.margin))
        return jnp.mean(optax.softmax_cross_entropy_with_integer_labels(jnp.where(legal, q, -1e9), label))

    tr = tuple(jnp.asarray(x) for x in train)

    @jax.jit
    def update(p, s, key):
        idx = jax.random.randint(key, (a.batch,), 0, tr[0].shape[0])
        value, g = jax.value_and_grad(loss)(p, *(x[idx] for x in tr))
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, value

    @jax.jit
    def alive(p, cells, agent, intent):
        return N.encoder_alive(p, N.planes_batch(cells, agent), jnp.zeros((cells.shape[0], 19), jnp.uint8), intent, net)

    @jax.jit
    def accuracy(p, cells, agent, intent, act):
        q = q_moves(p, cells, agent, intent)[:, P.PRIM0:P.PRIM0 + 4]
        return jnp.mean(jnp.argmax(q, axis=1) == act)

    @jax.jit
    def on_a_shortest_path(p, cells, agent, intent, act):
        choice = jnp.argmax(q_moves(p, cells, agent, intent)[:, P.PRIM0:P.PRIM0 + 4], axis=1)
        return jnp.mean(jnp.take_along_axis(good, choice[:, None], axis=1))

    k, losses, t0 = jax.random.PRNGKey(a.seed + 100), [], time.perf_counter()
    for i in range(a.updates + 1):
        if i % a.every == 0:
            print(json.dumps({"benchmark": "navigation_probe", "intentions": a.intentions, "loss": a.loss, "lr": lr,
                              "init": a.init, "intention_input": a.intention_input, "norm": a.norm, "seed": a.seed, "train_samples": int(tr[0].shape[0]),
                              "updates": i, "train_loss": round(float(np.mean(losses[-50:])), 4) if losses else None,
                              "held_out_move_accuracy": round(float(accuracy(params, *test)), 4),
                              "held_out_shortest_path_moves": round(float(on_a_shortest_path(params, *test)), 4),
                              "train_move_accuracy": round(float(accuracy(params, *seen)), 4),
                              "encoder_channels_alive": int(alive(params, *test[:3])),
                              "data_s": round(data_s, 1), "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)
        if i < a.updates:
            k, kk = jax.random.split(k)
            params, opt_state, value = update(params, opt_state, kk)
            losses.append(float(value))


if __name__ == "__main__":
    main()
