"""Issue 45, item 6: where executing stops paying for ceil.  Once J_com decides [do] (SPEC 7c),
the prices decide what ceil does: this sweeps the price of an evaluative request (the teacher
scoring an execution) against an instructive one, every price x seed a lane of ONE compiled
program through the programmatic API, ``ceil_jax.sweep``:

    python research/cost_sweep.py --task get_coal --teacher performance --budget 120000 --seeds 2 \\
        --evaluate 0.05 0.2 0.8 --set "encoder=(16,32,64,64)" jcom=head --out research/results/cost_sweep/NAME

Writes OUT/metrics.csv (every evaluation row of every lane: cost_index, seed, the three costs
and the metric columns), OUT/summary.jsonl (one JSON line per price and seed: the last
interval's execution share of the requests, level IV's share of the utterances, cost and
requests per training episode, final and best unseen success) and OUT/cost_sweep.png (those
against the price).  The price of an instructive request stays the SPEC's (0.01 correct, 0.05
wrong) unless --correct / --wrong say otherwise.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

import jax
import numpy as np

import ceil_jax
from ceil_jax import cli as CLI
from ceil_jax import config as C
from ceil_jax import plotting as PL

MEASURES = ("execution_share", "level_IV_share", "cost_per_episode", "requests_per_episode", "final_success")


def last_interval(rows: list[dict]) -> dict:
    """The measures of one lane's rows (in request order): over its last evaluation interval,
    the evaluative requests' share of all requests, level IV's share of the utterances, cost and
    requests per training episode; its final and best unseen success."""
    last = rows[-1]
    asked = last["instructive_requests"] + last["evaluative_requests"]
    spoken = sum(last[f"level_{k}"] for k in PL.LEVELS)
    return {"execution_share": last["evaluative_requests"] / asked if asked else float("nan"),
            "level_IV_share": last["level_IV"] / spoken if spoken else float("nan"),
            "cost_per_episode": float(last["cost_per_episode"]),
            "requests_per_episode": float(last["requests_per_episode"]),
            "final_success": float(last["eval_success"]), "best_success": max(float(r["eval_success"]) for r in rows)}


def summarise(table: list[dict]) -> list[dict]:
    """One line per (cost_index, seed) of a sweep's table (``TrainResult.table``)."""
    lanes = {}
    for r in table:
        lanes.setdefault((r["cost_index"], r["seed"]), []).append(r)
    out = []
    for (ci, seed), rows in sorted(lanes.items()):
        rows = sorted(rows, key=lambda r: r["requests"])
        out.append({"cost_index": ci, "seed": seed, "requests": int(rows[-1]["requests"]),
                    **{k: float(rows[-1][k]) for k in ("cost_correct", "cost_wrong", "cost_evaluate")},
                    **last_interval(rows)})
    return out


def figure(lines: list[dict], path: str, title: str) -> str:
    """Each measure against the price of an evaluative request: every seed a point, the mean a line."""
    plt = PL._plt()
    fig, axes = plt.subplots(1, len(MEASURES), figsize=(3.2 * len(MEASURES), 3.4))
    prices = sorted({ln["cost_evaluate"] for ln in lines})
    for ax, m in zip(axes, MEASURES):
        for ln in lines:
            ax.plot(ln["cost_evaluate"], ln[m], "o", alpha=0.6, color="tab:blue")
        ax.plot(prices, [np.nanmean([ln[m] for ln in lines if ln["cost_evaluate"] == p]) for p in prices], "-",
                color="tab:blue")
        ax.set_xscale("log")
        ax.set_xticks(prices, [f"{p:g}" for p in prices])
        ax.minorticks_off()
        ax.set_xlabel("cost of an evaluative request")
        ax.set_title(m.replace("_", " "), fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", default="ceil", choices=C.ALGOS)
    ap.add_argument("--task", default="get_coal")
    ap.add_argument("--teacher", default="performance", choices=C.TEACHERS)
    ap.add_argument("--budget", type=int, default=120_000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--eval-every", type=int, default=None, help="(default: the setting's, at most budget / 10)")
    ap.add_argument("--evaluate", type=float, nargs="+", default=[0.05, 0.2, 0.8],
                    help="the prices of an evaluative request, one setting each")
    ap.add_argument("--correct", type=float, default=None, help="an instructive request on a correct decision")
    ap.add_argument("--wrong", type=float, default=None, help="an instructive request on a wrong decision")
    ap.add_argument("--set", nargs="*", default=None, metavar="FIELD=VALUE", help="Config fields")
    ap.add_argument("--value", nargs="*", default=None, metavar="NAME=VALUE", help="Values other than the costs")
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--out", required=True, help="a new folder for metrics.csv, summary.jsonl, cost_sweep.png")
    ap.add_argument("--replot", action="store_true",
                    help="only draw OUT/cost_sweep.png again from OUT/summary.jsonl (a finished sweep)")
    args = ap.parse_args(argv)
    if args.replot:
        try:
            with open(os.path.join(args.out, "summary.jsonl")) as f:
                lines = [json.loads(x) for x in f if x.strip()]
            c = lines[0]["config"]
        except (OSError, ValueError, KeyError, IndexError) as e:
            print(f"error: --replot: {args.out!r} holds no finished sweep ({type(e).__name__}: {e})", file=sys.stderr)
            return 2
        print(figure(lines, os.path.join(args.out, "cost_sweep.png"), _title(c["algo"], c["task"], c["teacher"],
                     c["seeds"], c["budget"], lines[0]["cost_correct"], lines[0]["cost_wrong"])))
        return 0
    if os.path.exists(args.out) and os.listdir(args.out):
        print(f"error: {args.out!r} already holds results; choose another --out", file=sys.stderr)
        return 2
    try:
        fields = CLI.parse_pairs(args.set, set(C.FIELDS), "--set")
        config = C.setting_config("scratch", **dict(algo=args.algo, task=args.task, teacher=args.teacher,
                                                    budget=args.budget, seeds=args.seeds, eval_every=args.eval_every)
                                  | fields)
        values = config.values(**CLI.parse_pairs(args.value, set(C.Values.__dataclass_fields__), "--value"))
        base = values.as_dict()
        costs = [(base["cost_correct"] if args.correct is None else args.correct,
                  base["cost_wrong"] if args.wrong is None else args.wrong, e) for e in args.evaluate]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    result = ceil_jax.sweep(config, costs=costs, seeds=args.seeds, key=jax.random.PRNGKey(args.key), values=values)
    wall = time.perf_counter() - t0
    table = result.table
    columns = ["cost_index", "seed", "cost_correct", "cost_wrong", "cost_evaluate"] + \
        [k for k in table[0] if k not in ("cost_index", "seed", "cost_correct", "cost_wrong", "cost_evaluate")]
    with open(os.path.join(args.out, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns)
        w.writeheader()
        w.writerows(table)
    lines = summarise(table)
    with open(os.path.join(args.out, "summary.jsonl"), "w") as f:
        for ln in lines:
            f.write(json.dumps(ln | {"config": config.as_dict(), "values": base, "wall_s": round(wall, 1)},
                               default=str) + "\n")
            print(json.dumps(ln))
    figure(lines, os.path.join(args.out, "cost_sweep.png"),
           _title(args.algo, args.task, args.teacher, args.seeds, args.budget, costs[0][0], costs[0][1]))
    return 0


def _title(algo, task, teacher, seeds, budget, correct, wrong) -> str:
    return (f"{algo}, {task}, {teacher} teacher, {seeds} seeds x {budget:,} requests, "
            f"instructive requests {correct:g} / {wrong:g}")


if __name__ == "__main__":
    sys.exit(main())
