"""Learning curves (issue: learner and trainer): success on unseen layouts vs feedback requests
for ceil, hil and fil with the top-down teacher, 2 seeds each.

Writes ``<out>/learning_curve.csv`` (algo, seed, requests, eval_success, and the other metrics
of each evaluation point) and ``<out>/learning_curve.png`` (mean and range over seeds), and
prints one JSON line per algorithm with its final and best success and wall time.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ceil_jax import Config  # noqa: E402
from ceil_jax import training as TR  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--algos", default="ceil,hil,fil")
    ap.add_argument("--teacher", default="top_down")
    ap.add_argument("--task", default="bake_pork", help="main task (the issue's curve is bake_pork; a shorter one is a control)")
    ap.add_argument("--lr", type=float, default=None, help="learning rate (default: the algorithm's paper rate)")
    ap.add_argument("--budget", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--ratio", type=float, default=2.0, help="gradient samples per micro-step")
    ap.add_argument("--eval-every", type=int, default=30_000)
    ap.add_argument("--eval-layouts", type=int, default=100)
    ap.add_argument("--replay", type=int, default=1_000_000)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--merge", nargs="+", default=None, metavar="CSV",
                    help="only draw one figure from learning_curve.csv files of earlier runs into --out")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    if args.merge:
        return merge(args)
    rows = []
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for algo in args.algos.split(","):
        cfg = Config(algo=algo, teacher=args.teacher, task=args.task, budget=args.budget, seeds=args.seeds, n_worlds=args.worlds,
                     chunk=args.chunk, batch_size=args.batch, replay_ratio=args.ratio, eval_every=args.eval_every,
                     eval_layouts=args.eval_layouts, replay_capacity=args.replay)
        values = cfg.values() if args.lr is None else cfg.values(lr=args.lr)
        t0 = time.perf_counter()

        def progress(p, algo=algo):
            print(f"\r[{algo}] requests {p['requests']} / {p['budget']}  {p['requests_per_s']:.0f} req/s  "
                  f"eval {p['eval_success']}", end="", file=sys.stderr, flush=True)

        res = TR.train(cfg, jax.random.PRNGKey(0), values=values, progress=progress)
        print(file=sys.stderr)
        wall = time.perf_counter() - t0
        for r in res.table:
            rows.append({"algo": algo, "seed": r["lane"]} | {k: v for k, v in r.items() if k != "lane"})
        req, succ = res.requests, res.eval_success
        x = np.nanmean(req, 0)
        ax.plot(x, np.nanmean(succ, 0), label=algo)
        ax.fill_between(x, np.nanmin(succ, 0), np.nanmax(succ, 0), alpha=0.2)
        print(json.dumps({"benchmark": "learning_curve", "algo": algo, "task": args.task, "teacher": args.teacher, "lr": float(values.lr), "seeds": args.seeds,
                          "budget": args.budget, "replay_ratio": args.ratio, "final_success": res.final_success.tolist(),
                          "best_success": np.nanmax(succ, 1).tolist(), "wall_s": wall,
                          "curve_requests": x.tolist(), "curve_success_mean": np.nanmean(succ, 0).tolist()}), flush=True)
        write_outputs(args, rows, fig, ax)


def write_outputs(args, rows, fig, ax):
    """CSV and PNG so far (rewritten after each algorithm, so a long run leaves partial results)."""
    ax.set_xlabel("feedback requests")
    ax.set_ylabel("success on unseen layouts")
    ax.set_title(f"{getattr(args, 'task', 'bake_pork')}, {args.teacher} teacher, {args.seeds} seeds (mean, range)")
    ax.set_ylim(-0.02, 1.02)
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "learning_curve.png"), dpi=120)
    with open(os.path.join(args.out, "learning_curve.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def merge(args):
    rows = []
    for path in args.merge:
        with open(path) as f:
            rows += list(csv.DictReader(f))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for algo in dict.fromkeys(r["algo"] for r in rows):
        seeds = sorted({r["seed"] for r in rows if r["algo"] == algo})
        per = [[(float(r["requests"]), float(r["eval_success"])) for r in rows if r["algo"] == algo and r["seed"] == s]
               for s in seeds]
        n = min(len(p) for p in per)
        x = np.mean([[q[0] for q in p[:n]] for p in per], 0)
        y = np.array([[q[1] for q in p[:n]] for p in per])
        ax.plot(x, y.mean(0), label=f"{algo} ({len(seeds)} seeds)")
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    write_outputs(args, rows, fig, ax)


if __name__ == "__main__":
    main()
