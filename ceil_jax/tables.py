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
import os
from collections import defaultdict

import numpy as np

from . import tasks as T
from .run_data import LEVELS, RunData, _join, distinct_parts, merge_seeds, per_seed, variants

THRESHOLDS = (0.5, 0.7)


def _first_at(requests: np.ndarray, success: np.ndarray, rate: float):
    hit = np.flatnonzero(success >= rate)
    return int(requests[hit[0]]) if len(hit) else None


def _num(v) -> float:
    """A metric cell as a float (NaN where it is empty or not a number)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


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
                "evaluative_share": evaluative / asked if asked else math.nan,
                # SPEC 7c's calibration at the last evaluation: the classifier's mean estimate for
                # the main task at the unseen start states (beside final_success, the greedy
                # success from them), and Q([do]) against the best talk over the last interval
                "start_estimate": _num(last.get("calib_main_estimate", math.nan)),
                "do_q_gap": _num(last.get("do_q_gap", math.nan))}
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
    """The run's setting, task and teacher, e.g. "scratch bake_pork performance"."""
    c = run.config["config"]
    return f"{run.config['setting']} {c['task']} {c['teacher']}"


SPREAD = ("start_success", "final_success", "best_success")  # mean row: "mean (min-max)"


def _mean_cell(rows: list[dict], c: str) -> str:
    """The mean row's cell of column ``c``: the mean (with the min-max over seeds for the success
    columns); for requests to a threshold that some seed never reached, how many seeds did."""
    vals = [r[c] for r in rows]
    if c.startswith("requests_to_") and any(v is None for v in vals):
        return f"{sum(v is not None for v in vals)}/{len(vals)} seeds"
    vals = np.array(vals, float)
    if np.isnan(vals).any():
        return "-"
    m = _cell(float(vals.mean()))
    return f"{m} ({_cell(float(vals.min()))}-{_cell(float(vals.max()))})" if c in SPREAD else m


def ordered(runs: list[RunData]) -> list[RunData]:
    """``runs`` with one RunData per experiment (its seeds' folders merged, ``merge_seeds``; every
    swept value its own), labels told apart within a setting, task and teacher as the figures
    do (``distinct_parts``: e.g. the budget), ordered by setting, task, teacher, algorithm, label."""
    rs = [r for r in merge_seeds([v for run in runs for v in variants(run)]) if r.rows]
    groups = defaultdict(list)
    for r in rs:
        groups[(r.config["setting"], r.config["config"]["task"], r.config["config"]["teacher"])].append(r)
    named = [r._replace(label=_join(r.label, p)) for g in groups.values() for r, p in zip(g, distinct_parts(g))]
    return sorted(named, key=lambda r: (
        r.config["setting"] != "scratch", r.config["setting"], r.config["config"]["task"],
        r.config["config"]["teacher"], r.config["config"]["algo"], r.label))


def _name(run: RunData) -> str:
    """A run's cell: its folder's name (the folders of its seeds, joined) and its label."""
    folders = " + ".join(sorted(f"`{os.path.basename(os.path.normpath(f))}`" for f in run.folder.split("+")))
    return f"{folders}: {run.label}"


def markdown(runs: list[RunData]) -> str:
    """Two markdown tables over ``runs`` (``ordered``: the seeds of one experiment in several
    folders as one): the outcome per seed with each experiment's mean (and min-max of the success
    columns over seeds), and rho per task of the main task's tree at the end."""
    cols = ["requests", "start_success", "final_success", "best_success", "requests_to_50", "requests_to_70", "requests_per_episode",
            "cost_per_episode", "live_accuracy", "evaluative_share", "start_estimate", "do_q_gap"] + [f"level_{k}" for k in LEVELS]
    lines = ["| run | setting, task, teacher | seed | " + " | ".join(cols) + " |", "|---|---|---|" + "---|" * len(cols)]
    tables = [(run, sorted(run_table(run), key=lambda r: r["seed"])) for run in ordered(runs)]
    for run, rows in tables:
        for r in rows:
            lines.append(f"| {_name(run)} | {where(run)} | {r['seed']} | " + " | ".join(_cell(r[c]) for c in cols) + " |")
        if len(rows) > 1:
            lines.append(f"| {_name(run)} | {where(run)} | mean | " + " | ".join(_mean_cell(rows, c) for c in cols) + " |")
    rho = list(dict.fromkeys(c for _, rows in tables for r in rows for c in r if c.startswith("rho_")))
    rho_lines = ["| run | setting, task, teacher | seed | " + " | ".join(c[4:] for c in rho) + " |",
                 "|---|---|---|" + "---|" * len(rho)]
    for run, rows in tables:
        for r in rows:
            rho_lines.append(f"| {_name(run)} | {where(run)} | {r['seed']} | " + " | ".join(_cell(r.get(c, math.nan)) for c in rho)
                             + " |")
    return "\n".join(lines) + "\n\nrho at the end (the performance teacher's estimate of each task's execution " \
        "success):\n\n" + "\n".join(rho_lines) + "\n"
