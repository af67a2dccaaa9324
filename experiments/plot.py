"""Compare run folders: ``python experiments/plot.py runs/* --out figures``.

Draws, as PNGs in --out:
  success_<setting>_<task>_<teacher>.png  success vs requests per algorithm (mean +/- std over seeds),
                                          one figure per setting/task/teacher (the paper's Fig. 3 and,
                                          for env_adapt/task_adapt folders, its adaptation results);
  levels_<setting>_<task>_<teacher>.png   utterance levels I-IV over requests per algorithm (Fig. 4).
"""
import argparse
import csv
import json
import os
import sys
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(folder):
    with open(os.path.join(folder, "config.json")) as f:
        cfg = json.load(f)
    with open(os.path.join(folder, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    return cfg, rows


def curves(rows, column):
    """requests [P] (mean over seeds) and values [seeds, P] truncated to the shortest seed."""
    by_seed = defaultdict(list)
    for r in rows:
        by_seed[int(r["seed"])].append((float(r["requests"]), float(r[column])))
    n = min(len(v) for v in by_seed.values())
    req = np.mean([[p[0] for p in v[:n]] for v in by_seed.values()], 0)
    val = np.array([[p[1] for p in v[:n]] for v in by_seed.values()])
    return req, val


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders written by experiments/run.py")
    ap.add_argument("--out", default="figures")
    args = ap.parse_args(argv)
    groups = defaultdict(list)
    for folder in args.runs:
        try:
            cfg, rows = load(folder)
        except (OSError, json.JSONDecodeError, KeyError) as e:
            print(f"error: {folder!r} is not a complete run folder ({e})", file=sys.stderr)
            return 2
        if not rows:
            print(f"skipping {folder}: no metrics yet", file=sys.stderr)
            continue
        c = cfg["config"]
        groups[(cfg["setting"], c["task"], c["teacher"])].append((c["algo"], folder, rows))
    os.makedirs(args.out, exist_ok=True)
    written = []
    for (setting, task, teacher), runs in sorted(groups.items()):
        tag = f"{setting}_{task}_{teacher}"
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for algo, folder, rows in sorted(runs):
            req, val = curves(rows, "eval_success")
            line, = ax.plot(req, val.mean(0), lw=2, label=f"{algo} ({val.shape[0]} seeds)")
            ax.fill_between(req, val.mean(0) - val.std(0), val.mean(0) + val.std(0), alpha=0.2, color=line.get_color())
        ax.set_xlabel("feedback requests")
        ax.set_ylabel("success on unseen layouts")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{setting}: {task}, {teacher} teacher")
        ax.legend()
        fig.tight_layout()
        path = os.path.join(args.out, f"success_{tag}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
        fig, axes = plt.subplots(1, len(runs), figsize=(3.2 * len(runs), 3.2), squeeze=False)
        for ax, (algo, folder, rows) in zip(axes[0], sorted(runs)):
            levels = []
            for k in ("I", "II", "III", "IV"):
                req, val = curves(rows, f"level_{k}")
                levels.append(val.sum(0))
            lv = np.array(levels)
            frac = lv / np.maximum(lv.sum(0, keepdims=True), 1)
            ax.stackplot(req, frac, labels=["I", "II", "III", "IV"])
            ax.set_title(algo)
            ax.set_ylim(0, 1)
            ax.set_xlabel("requests")
        axes[0][0].set_ylabel("fraction of utterances")
        axes[0][-1].legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        path = os.path.join(args.out, f"levels_{tag}.png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    for p in written:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
