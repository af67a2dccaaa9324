"""Learning curves: success on unseen layouts vs feedback requests, per algorithm and seed, with
the live measures beside it (live accuracy: the share of talking decisions the teacher accepted;
greedy accuracy on the fixed held-out expert-labelled states, navigation and the rest apart;
the loss terms, the spread of Q and the batch composition).

Each algorithm is one ``driver.Run`` of ``--seeds`` learners (one compiled program).  The
outputs in ``--out`` are rewritten at every evaluation point, so a long run killed midway keeps
what it measured:

  learning_curve.csv    one row per evaluation point per seed (algo, seed, the metrics.csv columns)
  learning_curve.jsonl  one JSON line per algorithm when it finishes (its configuration, final and
                        best success, requests to 50% and 70%, wall time, compile time)
  learning_curve.png    success vs requests (mean and range over seeds) and live accuracy

Configuration: ``--preset`` (SPEC 6b) plus ``--set FIELD=VALUE`` for any ``Config`` field and
``--value NAME=VALUE`` for any ``Values`` field (for example ``--set beta=0 --value lr=3e-4``).
``--sweep NAME=V1,V2,...`` trains one lane per value of a ``Values`` field (x seeds) in the same
compiled program, seed s of every value starting from the same key; each value is its own label.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import sys
import time

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ceil_jax import Config, Values  # noqa: E402
from ceil_jax.config import FIELDS  # noqa: E402
from ceil_jax import cli as CLI  # noqa: E402
from ceil_jax import diagnostics as D  # noqa: E402
from ceil_jax import driver as DR  # noqa: E402


def _pairs(items, allowed, what):
    """cli.parse_pairs, exiting with its one-line message."""
    try:
        return CLI.parse_pairs(items, allowed, what)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--algos", default="ceil,hil")
    ap.add_argument("--teacher", default="top_down")
    ap.add_argument("--task", default="bake_pork")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--budget", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--eval-every", type=int, default=20_000)
    ap.add_argument("--eval-layouts", type=int, default=100)
    ap.add_argument("--replay", type=int, default=1_000_000)
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="train seeds FIRST..FIRST+SEEDS-1: seed s is the same learner whether it runs alone or "
                         "beside others, so the seeds of one curve can run as separate invocations into one --out")
    ap.add_argument("--set", nargs="*", default=None, metavar="FIELD=VALUE", help="Config fields")
    ap.add_argument("--value", nargs="*", default=None, metavar="NAME=VALUE", help="Values fields")
    ap.add_argument("--sweep", default=None, metavar="NAME=V1,V2", help="one lane per value of a Values field")
    ap.add_argument("--trace", action="store_true",
                    help="after training, trace each learner's greedy evaluation (diagnostics.trace_greedy) into the JSONL")
    ap.add_argument("--label", default=None, help="name of this variant in the outputs (default: the algo)")
    ap.add_argument("--out", required=True, help="folder for the CSV, JSONL and PNG")
    ap.add_argument("--merge", nargs="+", default=None, metavar="CSV",
                    help="only draw one figure from learning_curve.csv files of earlier runs into --out")
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    if args.merge:
        rows = []
        for path in args.merge:
            with open(path) as f:
                rows += list(csv.DictReader(f))
        return draw(args.out, rows, args.task, args.teacher)
    fields = set(FIELDS)
    sets = _pairs(args.set, fields, "--set")
    value_names = {f.name for f in dataclasses.fields(Values)}
    vals = _pairs(args.value, value_names, "--value")
    sweep_name, sweep_values = None, [None]
    if args.sweep:
        sweep_name, _, text = args.sweep.partition("=")
        if sweep_name not in value_names or not text:
            raise SystemExit(f"error: --sweep takes NAME=V1,V2 with NAME one of: {', '.join(sorted(value_names))}")
        sweep_values = [float(x) for x in text.split(",")]
    csv_path = os.path.join(args.out, "learning_curve.csv")
    rows = []
    if os.path.exists(csv_path):  # several invocations may add variants to one folder
        with open(csv_path) as f:
            rows = list(csv.DictReader(f))
    for algo in args.algos.split(","):
        label = args.label or algo
        cfg = Config(**({"algo": algo, "teacher": args.teacher, "task": args.task, "preset": args.preset,
                         "budget": args.budget, "seeds": args.seeds, "n_worlds": args.worlds,
                         "eval_every": args.eval_every, "eval_layouts": args.eval_layouts,
                         "replay_capacity": args.replay} | sets))
        lane_values = [cfg.values(**(vals | ({sweep_name: v} if sweep_name else {}))) for v in sweep_values]
        names = [label if v is None else f"{label} {sweep_name}={v:g}" for v in sweep_values]
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        rows = [r for r in rows if not (r["label"] in names and int(r["seed"]) in seeds)]
        t0 = time.perf_counter()
        key = jax.random.PRNGKey(args.key)
        lanes, keys = DR.lane_grid(key, lane_values, args.seeds, args.first_seed)  # lane = value index * seeds + seed
        run = DR.Run(cfg, key, lanes, keys=keys)

        def on_rows(new, label=label, names=names, algo=algo, run=run, t0=t0, cfg=cfg):
            for r in new:
                vi, seed = divmod(r["lane"], args.seeds)
                rows.append({"label": names[vi], "algo": algo, "seed": args.first_seed + seed}
                            | {k: v for k, v in r.items() if k != "lane"})
            write_csv(csv_path, rows)
            draw(args.out, rows, args.task, args.teacher)
            p = run.progress()
            print(f"[{label}] requests {p['requests']} / {cfg.budget}  {p['requests_per_s']:.0f} req/s  "
                  f"eval {p['eval_success']}  {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

        run.run(on_rows=on_rows)  # the CLI's driver loop (driver.Run.run)
        req_all, succ_all = run.curves()
        live_all = run.curves("live_accuracy")[1]
        wall = round(time.perf_counter() - t0, 1)
        for vi, (name, values) in enumerate(zip(names, lane_values)):
            part = slice(vi * args.seeds, (vi + 1) * args.seeds)
            req, succ, live = req_all[part], succ_all[part], live_all[part]
            # the last value measured (None where a column was never measured: frl never talks,
            # so it has no live accuracy)
            last = lambda a: [float(row[~np.isnan(row)][-1]) if (~np.isnan(row)).any() else None  # noqa: E731
                              for row in a]
            reach = lambda rate: [int(r[np.flatnonzero(s >= rate)[0]]) if (s >= rate).any() else None  # noqa: E731
                                  for r, s in zip(req, succ)]
            line = {"benchmark": "learning_curve", "label": name, "algo": algo, "task": args.task,
                    "teacher": args.teacher, "seeds": list(seeds), "budget": args.budget,
                    "lanes_in_program": len(lanes), "config": {k: getattr(cfg, k) for k in sorted(fields)},
                    "values": values.as_dict(),
                    "final_success": last(succ), "best_success": np.nanmax(succ, 1).tolist(),
                    "final_live_accuracy": last(live), "requests_to_50": reach(0.5), "requests_to_70": reach(0.7),
                    "updates": run.counters["updates"], "wall_s": wall,
                    "compile_s": round(run.counters["compile_s"], 1),
                    "machine": f"{os.cpu_count()} CPU cores, {jax.devices()[0].platform}"}
            if args.trace:  # where the final greedy evaluation of each seed goes wrong
                line["trace"] = [D.trace_greedy(jax.tree.map(lambda x: x[lane], run.learner.params), cfg, values,
                                                args.eval_layouts) for lane in range(part.start, part.stop)]
            with open(os.path.join(args.out, "learning_curve.jsonl"), "a") as f:
                f.write(json.dumps(line) + "\n")
            print(json.dumps(line), flush=True)


def write_csv(path, rows):
    cols = list(dict.fromkeys(k for r in rows for k in r))
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def draw(out, rows, task, teacher):
    """Success (left) and live accuracy (right) vs requests: mean and range over seeds per label."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for label in dict.fromkeys(r["label"] for r in rows):
        mine = [r for r in rows if r["label"] == label]
        seeds = sorted({str(r["seed"]) for r in mine})
        for ax, metric in zip(axes, ("eval_success", "live_accuracy")):
            per = [[(float(r["requests"]), float(r[metric])) for r in mine if str(r["seed"]) == s] for s in seeds]
            n = min(len(p) for p in per)
            if n == 0:
                continue
            x = np.mean([[q[0] for q in p[:n]] for p in per], 0)
            y = np.array([[q[1] for q in p[:n]] for p in per])
            line, = ax.plot(x, np.nanmean(y, 0), label=f"{label} ({len(seeds)} seeds)")
            ax.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), alpha=0.2, color=line.get_color())
    for ax, name in zip(axes, ("success on 100 unseen layouts", "live accuracy (teacher accepted)")):
        ax.set_xlabel("feedback requests per seed")
        ax.set_ylabel(name)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{task}, {teacher} teacher (mean and range over seeds)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "learning_curve.png"), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
