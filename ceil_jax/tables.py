"""Tables of run folders: what each learner reached, per seed, read from metrics.csv alone.

``run_table(run)`` gives, for every seed of a run folder (``plotting.load``): the unseen success
at request 0 (an adaptation's transfer point: the starting policy on the new layouts or task), the
final and best unseen success, the requests at which it first reached 50% and 70%, and at its last evaluation
point (the interval since the one before) the requests and cost per training episode, the live
accuracy, the evaluative share of its requests, the fraction of its utterances at each level, and
rho of every task of the main task's tree.  ``markdown(runs)`` writes them as tables
(``experiments/run_table.py``).
"""
from __future__ import annotations

import math

import numpy as np

from . import tasks as T
from .plotting import LEVELS, RunData, per_seed, variants

THRESHOLDS = (0.5, 0.7)


def _first_at(requests: np.ndarray, success: np.ndarray, rate: float):
    hit = np.flatnonzero(success >= rate)
    return int(requests[hit[0]]) if len(hit) else None


def run_table(run: RunData) -> list[dict]:
    """One dict per seed (see the module docstring); NaN where a column was never measured."""
    task = run.config["config"]["task"]
    tree = [T.NAMES[t] for t in T.subtree(task)]
    out = []
    for seed, (req, succ) in per_seed(run.rows, "eval_success").items():
        mine = [r for r in run.rows if int(r["seed"]) == seed]
        last = mine[-1]
        levels = np.array([last.get(f"level_{k}", math.nan) for k in LEVELS], float)
        n_levels = levels.sum()
        instructive, evaluative = last.get("instructive_requests", math.nan), last.get("evaluative_requests", math.nan)
        asked = instructive + evaluative
        row = {"seed": seed, "requests": int(req[-1]),
               "start_success": float(succ[0]) if req[0] == 0 else math.nan, "final_success": float(succ[-1]),
               "best_success": float(np.nanmax(succ))}
        row |= {f"requests_to_{int(100 * t)}": _first_at(req, succ, t) for t in THRESHOLDS}
        row |= {"requests_per_episode": last.get("requests_per_episode", math.nan),
                "cost_per_episode": last.get("cost_per_episode", math.nan),
                "live_accuracy": last.get("live_accuracy", math.nan),
                "evaluative_share": evaluative / asked if asked else math.nan}
        row |= {f"level_{k}": (levels[i] / n_levels if n_levels else math.nan) for i, k in enumerate(LEVELS)}
        row |= {f"rho_{name}": last.get(f"rho_{name}", math.nan) for name in tree}
        out.append(row)
    return out


def _cell(v, digits=2) -> str:
    if v is None:
        return "never"
    if isinstance(v, float) and math.isnan(v):
        return "-"
    if isinstance(v, int) or abs(v) >= 1000:
        return f"{round(v):,}"
    return f"{v:.{digits}f}"


def where(run: RunData) -> str:
    """The run's setting and task, e.g. "scratch bake_pork", "task_adapt smelt_silver"."""
    return f"{run.config['setting']} {run.config['config']['task']}"


def markdown(runs: list[RunData]) -> str:
    """Two markdown tables over ``runs``: the outcome per seed (with each run's mean), and rho per
    task of the main task's tree at the end.  Rows are named by the run's label and its setting."""
    cols = ["requests", "start_success", "final_success", "best_success", "requests_to_50", "requests_to_70", "requests_per_episode",
            "cost_per_episode", "live_accuracy", "evaluative_share"] + [f"level_{k}" for k in LEVELS]
    lines = ["| run | setting | seed | " + " | ".join(cols) + " |", "|---|---|---|" + "---|" * len(cols)]
    tables = [(v, run_table(v)) for run in runs for v in variants(run)]
    for run, rows in tables:
        for r in rows:
            lines.append(f"| {run.label} | {where(run)} | {r['seed']} | " + " | ".join(_cell(r[c]) for c in cols) + " |")
        if len(rows) > 1:
            means = [np.mean([r[c] for r in rows]) if all(isinstance(r[c], (int, float)) for r in rows) else None
                     for c in cols]
            lines.append(f"| {run.label} | {where(run)} | mean | " + " | ".join("" if m is None else _cell(float(m)) for m in means)
                         + " |")
    rho = list(dict.fromkeys(c for _, rows in tables for r in rows for c in r if c.startswith("rho_")))
    rho_lines = ["| run | setting | seed | " + " | ".join(c[4:] for c in rho) + " |",
                 "|---|---|---|" + "---|" * len(rho)]
    for run, rows in tables:
        for r in rows:
            rho_lines.append(f"| {run.label} | {where(run)} | {r['seed']} | " + " | ".join(_cell(r.get(c, math.nan)) for c in rho)
                             + " |")
    return "\n".join(lines) + "\n\nrho at the end (the performance teacher's estimate of each task's execution " \
        "success):\n\n" + "\n".join(rho_lines) + "\n"
