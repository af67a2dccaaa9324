"""Probe: how fast does the learner's network learn the teacher's labels by supervised training?

Collects oracle-talker decisions (every one labelled with the top-down teacher's answer), keeps
the last ``--held-out`` as a test set, and trains the Q-network alone on the rest with the
max-margin loss (``--loss margin``, SPEC 6) or softmax cross-entropy over the legal decisions
(``--loss ce``), Adam, batch ``--batch``.  Every ``--every`` updates prints one JSON line with the
held-out accuracy of the greedy legal choice on the four moves and on all other labels, so the
length of the navigation plateau can be compared across losses, learning rates and
initialisations; the same accuracy on as many training records tells fitting from generalising,
and ``encoder_channels_alive`` counts the encoder's last-layer channels still active anywhere (``--init``: a ``jax.nn.initializers`` name for the kernels).
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ceil_jax import Config
from ceil_jax import diagnostics as D
from ceil_jax import losses as L
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import world as W


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--loss", choices=("margin", "ce"), default="margin")
    ap.add_argument("--lr", type=float, default=None, help="(default: the default preset's hil rate)")
    ap.add_argument("--init", default="lecun_normal")
    ap.add_argument("--updates", type=int, default=4000)
    ap.add_argument("--records", type=int, default=110_000)
    ap.add_argument("--held-out", type=int, default=8000)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--seed", type=int, default=2, help="key of the network initialisation")
    ap.add_argument("--input", choices=("planes", "planes+offsets"), default="planes",
                    help="planes: the SPEC's 16 observation planes; planes+offsets: two more planes holding "
                         "each cell's row and column offset from the agent (/9), a CoordConv-style probe "
                         "outside the SPEC")
    ap.add_argument("--trace", action="store_true", help="after the last update, trace the greedy evaluation")
    a = ap.parse_args()
    cfg = Config(algo="hil", preset="paper", n_worlds=256)
    proto = P.make(cfg)
    rep, _, k = D.expert_replay(proto, cfg, cfg.values(), proto.init(jax.random.PRNGKey(0)), jax.random.PRNGKey(1), a.records)
    r = jax.tree.map(lambda x: x[:int(rep.size[0])], rep.records)  # the transition ring
    r = jax.tree.map(lambda x: x[np.asarray(r.has_label & (r.kind == RB.TRANSITION))], r)
    n = r.kind.shape[0]
    train, test = jax.tree.map(lambda x: x[:n - a.held_out], r), jax.tree.map(lambda x: x[n - a.held_out:], r)
    net = N.QNetwork(kernel_init=a.init)

    def grid_of(cells, agent):
        g = jax.vmap(W.planes)(cells, agent)
        if a.input == "planes":
            return g
        idx = jnp.arange(g.shape[1], dtype=jnp.float32)
        rows = (idx[None, :, None] - agent[:, 0, None, None]) / 9.0
        cols = (idx[None, None, :] - agent[:, 1, None, None]) / 9.0
        shape = g.shape[:3]
        return jnp.concatenate([g.astype(jnp.float32), jnp.broadcast_to(rows, shape)[..., None],
                                jnp.broadcast_to(cols, shape)[..., None]], axis=-1)

    def q_of(p, b):
        return net.apply({"params": p}, grid_of(b.cells, b.agent.astype(jnp.int32)), b.inventory, b.intention)[0]

    dummy = N.dummy_inputs()
    params = net.init(jax.random.PRNGKey(a.seed), grid_of(dummy[0][..., 0], jnp.ones((1, 2), jnp.int32)),
                      *dummy[1:])["params"]
    default = Config(algo="hil").values()  # the default preset's (the one home of defaults)
    lr = float(default.lr) if a.lr is None else a.lr
    opt = optax.adam(lr)
    opt_state = opt.init(params)

    def loss(p, b):
        q = q_of(p, b)
        if a.loss == "margin":
            return jnp.mean(L.margins(q, b.label, b.legal, default.margin))
        return jnp.mean(optax.softmax_cross_entropy_with_integer_labels(jnp.where(b.legal, q, -1e9), b.label))

    @jax.jit
    def update(p, s, key):
        b = jax.tree.map(lambda x: x[jax.random.randint(key, (a.batch,), 0, train.kind.shape[0])], train)
        value, g = jax.value_and_grad(loss)(p, b)
        u, s = opt.update(g, s, p)
        return optax.apply_updates(p, u), s, value

    seen = jax.tree.map(lambda x: x[:a.held_out], train)  # as many training records, to tell fit from generalisation

    @jax.jit
    def accuracy(p, d):
        q = jnp.where(d.legal & (jnp.arange(P.N_DECISIONS) != P.DO), q_of(p, d), -1e9)
        ok = jnp.argmax(q, axis=1) == d.label
        move = (d.label >= P.PRIM0) & (d.label < P.PRIM0 + 4)
        return jnp.sum(ok & move) / jnp.sum(move), jnp.sum(ok & ~move) / jnp.sum(~move)

    @jax.jit
    def alive(p):
        return N.encoder_alive(p, grid_of(test.cells, test.agent.astype(jnp.int32)), test.inventory, test.intention, net)

    t0, losses = time.perf_counter(), []
    for i in range(a.updates + 1):
        if i % a.every == 0:
            move_acc, other_acc = accuracy(params, test)
            fit_move, _ = accuracy(params, seen)
            print(json.dumps({"benchmark": "margin_probe", "loss": a.loss, "lr": lr, "init": a.init, "input": a.input, "seed": a.seed,
                              "updates": i, "train_loss": round(float(np.mean(losses[-50:])), 4) if losses else None,
                              "held_out_move_accuracy": round(float(move_acc), 4),
                              "held_out_other_accuracy": round(float(other_acc), 4),
                              "train_move_accuracy": round(float(fit_move), 4),
                              "encoder_channels_alive": int(alive(params)),
                              "wall_s": round(time.perf_counter() - t0, 1)}), flush=True)
        if i < a.updates:
            k, kk = jax.random.split(k)
            params, opt_state, value = update(params, opt_state, kk)
            losses.append(float(value))
    if a.trace and a.input == "planes":
        summary = D.trace_greedy(params, cfg.replace(eval_layouts=100), cfg.values(), 100)
        print(json.dumps({"benchmark": "margin_probe_trace", "updates": a.updates, **summary}), flush=True)


if __name__ == "__main__":
    main()
