"""Where the margin violations sit: train one learner for --budget requests, then score the
current network on the labelled transition records of its replay (the newest --records, so
mostly states the network has trained on a few times at most) and break the margin down by the
kind of label (push of a task, primitive, [done]), by whether the learner's own decision was
correct (label = decision) or the teacher corrected it, and by intention.

Per group: records, the share of all margin loss the group carries, mean margin against every
legal competitor and against wrong ones only, the share whose greedy choice the teacher accepts,
the kind of the best wrong competitor, and Q(label), Q(best wrong) means.  Prints one JSON line
per group and writes them to --out (JSONL).

    python research/probes/margin_breakdown.py --algo ceil --budget 60000 --out research/results/probes/x.jsonl
    python research/probes/margin_breakdown.py --algo ceil --value eps_do=0 --set batch_shares=1,0,0 ...
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import cli as CLI
from ceil_jax import diagnostics as D
from ceil_jax import driver as DR
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import tasks as T
from ceil_jax import world as W
from ceil_jax.config import FIELDS, Config, Values


def kind_of(u):
    """0 task push, 1 primitive, 2 [do], 3 [done]."""
    u = np.asarray(u)
    return np.where(u < T.N_TASKS, 0, np.where(u < P.DO, 1, np.where(u == P.DO, 2, 3)))


KINDS = ("push", "primitive", "do", "done")


def score(config: Config, params, recs, chunk=2048):
    """Per record: Q [n, 30] of the current network."""
    net = N.for_config(config)

    @jax.jit
    def q_of(p, cells, agent, inv, intention):
        q, _ = net.apply({"params": p}, jax.vmap(W.planes)(cells, agent), inv, intention)
        return q

    out = []
    for s in range(0, len(recs.kind), chunk):
        sl = slice(s, s + chunk)
        out.append(np.asarray(q_of(params, jnp.asarray(recs.cells[sl]), jnp.asarray(recs.agent[sl], jnp.int32),
                                   jnp.asarray(recs.inventory[sl]), jnp.asarray(recs.intention[sl]))))
    return np.concatenate(out)


def breakdown(q, r, lam):
    """The groups' statistics (list of dicts) for Q [n, 30] and records r (numpy)."""
    dec = np.arange(P.N_DECISIONS)
    not_do = dec[None] != P.DO
    q_label = q[np.arange(len(q)), r.label]
    comp_all = r.legal & not_do & (dec[None] != r.label[:, None])
    comp_wrong = comp_all & ~r.accept
    best = lambda m: np.max(np.where(m, q, -np.inf), axis=1)  # noqa: E731
    m_all = np.where(comp_all.any(1), np.maximum(0, lam + best(comp_all) - q_label), 0.0)
    m_wrong = np.where(comp_wrong.any(1), np.maximum(0, lam + best(comp_wrong) - q_label), 0.0)
    best_wrong = np.argmax(np.where(comp_wrong, q, -np.inf), axis=1)
    greedy = np.argmax(np.where(r.legal & not_do, q, -np.inf), axis=1)
    hit = r.accept[np.arange(len(q)), greedy]
    own = r.decision == r.label  # the learner's decision was correct (its own label)
    lk = kind_of(r.label)
    groups = [("all", np.ones(len(q), bool))]
    for k in (0, 1, 3):
        groups += [(f"label {KINDS[k]}, learner correct", (lk == k) & own),
                   (f"label {KINDS[k]}, teacher corrected", (lk == k) & ~own)]
    for t in range(T.N_TASKS):
        m = r.intention == t
        if m.sum() >= 50:
            groups.append((f"intention {T.NAMES[t]}", m))
    total = max(m_wrong.sum(), 1e-9)
    rows = []
    for name, m in groups:
        if not m.any():
            continue
        bw = kind_of(best_wrong[m & comp_wrong.any(1)])
        rows.append({"group": name, "records": int(m.sum()), "share_of_margin_vs_wrong": float(m_wrong[m].sum() / total),
                     "margin_vs_all": float(m_all[m].mean()), "margin_vs_wrong": float(m_wrong[m].mean()),
                     "violated_vs_wrong": float((m_wrong[m] > 0).mean()),
                     "greedy_accepted": float(hit[m].mean()),
                     "accepted_per_record": float(r.accept[m].sum(1).mean()),
                     "best_wrong_kind": {KINDS[k]: float((bw == k).mean()) for k in (0, 1, 3)} if len(bw) else {},
                     "q_label": float(q_label[m].mean()),
                     "q_best_wrong": float(np.nanmean(np.where(comp_wrong[m].any(1), best(comp_wrong)[m], np.nan)))})
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algo", default="ceil")
    ap.add_argument("--task", default="bake_pork")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--budget", type=int, default=60_000)
    ap.add_argument("--records", type=int, default=20_000, help="newest labelled transition records scored")
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--set", nargs="*", default=None, metavar="FIELD=VALUE")
    ap.add_argument("--value", nargs="*", default=None, metavar="NAME=VALUE")
    ap.add_argument("--label", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    try:
        sets = CLI.parse_pairs(args.set, set(FIELDS), "--set")
        vals = CLI.parse_pairs(args.value, {f.name for f in dataclasses.fields(Values)}, "--value")
    except ValueError as e:
        ap.error(str(e))
    cfg = Config(**({"algo": args.algo, "task": args.task, "preset": args.preset, "budget": args.budget,
                     "seeds": 1, "eval_every": args.budget} | sets))
    t0 = time.perf_counter()
    run = DR.Run(cfg, jax.random.PRNGKey(args.key), [cfg.values(**vals)])
    while not run.finished():
        run.step()
    train_s = time.perf_counter() - t0
    rep = jax.tree.map(lambda x: x[0], run.learner.replay)
    n_t, pos = int(rep.size[0]), int(rep.pos[0])
    order = (pos - 1 - np.arange(n_t)) % rep.seg[0]  # newest first, within the transition segment
    r = jax.tree.map(lambda x: np.asarray(x)[order], rep.records)
    r = jax.tree.map(lambda x: x[r.has_label & (r.kind == RB.TRANSITION)][:args.records], r)
    q = score(cfg, jax.tree.map(lambda x: x[0], run.learner.params), r)
    last = run.rows[-1]
    head = {"benchmark": "margin_breakdown", "label": args.label or args.algo, "algo": args.algo,
            "requests": int(last["requests"]), "updates": int(last["updates"]), "eval_success": last["eval_success"],
            "live_accuracy": last["live_accuracy"], "loss_margin": last["loss_margin"], "train_s": round(train_s, 1),
            "config": cfg.as_dict(), "values": vals}
    for row in [head] + [{"benchmark": "margin_breakdown", "label": head["label"]} | g
                         for g in breakdown(q, r, float(cfg.values(**vals).margin))]:
        D.emit(row, args.out)


if __name__ == "__main__":
    main()
