"""Run folders as data: what every figure and table reads, without drawing anything.

A run folder (``experiments/run.py``) holds config.json and metrics.csv; ``load`` reads them into a
``RunData`` with its label.

  ``label(config_json)``    "algo" plus the CLI choices that differ from its defaults
  ``variants(run)``         a swept run's learners, one RunData per value
  ``per_seed``, ``mean_curve``, ``level_fractions``   a metric column per seed, over seeds, levels
  ``groups``, ``merge_seeds``   runs per (setting, task, teacher); seeds trained apart as one run
  ``distinct_parts``, ``common_parts``   what tells a figure's labels apart, and what they share
"""
from __future__ import annotations

import csv
import json
import os
from collections import defaultdict
from typing import NamedTuple

import numpy as np

LEVELS = ("I", "II", "III", "IV")
TEACHER_FREE = ("fil", "frl")  # their curves do not depend on the teacher
# fields that say how a run was driven or laid out, not what learner it is
_NOT_IN_LABEL = ("budget", "seeds", "eval_every", "eval_layouts", "eval_seed", "heldout_states", "devices", "kernels",
                 "lane_map", "chunk")


class RunData(NamedTuple):
    folder: str
    config: dict  # config.json
    rows: list  # metrics.csv rows, numbers as floats
    label: str


def load(folder: str) -> RunData:
    """A run folder's config.json and metrics.csv; ValueError if either is missing or unreadable."""
    try:
        with open(os.path.join(folder, "config.json")) as f:
            cfg = json.load(f)
        with open(os.path.join(folder, "metrics.csv")) as f:
            rows = [{k: (v if k == "sweep" else _num(v)) for k, v in r.items()} for r in csv.DictReader(f)]
        cfg["config"]["algo"], cfg["setting"]  # noqa: B018  (the keys every figure reads)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{folder!r} is not a complete run folder ({type(e).__name__}: {e})") from None
    return RunData(folder, cfg, rows, label(cfg))


def variants(run: RunData) -> list[RunData]:
    """A run folder's learners as one RunData per swept value (``--sweep``: its rows carry a
    'sweep' column "NAME=V"; each variant's label names its value), or ``[run]`` without a
    sweep."""
    names = list(dict.fromkeys(r.get("sweep") for r in run.rows))
    if not any(isinstance(n, str) and n for n in names):
        return [run]
    out = []
    for text in names:
        name, _, v = str(text).partition("=")
        cfg = dict(run.config) | {"values": dict(run.config.get("values", {})) | {name: float(v)}}
        rows = [r for r in run.rows if r.get("sweep") == text]
        out.append(RunData(run.folder, cfg, rows, label(cfg)))
    return out


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan") if v in ("", None) else v


def label(cfg: dict, levels: bool = False) -> str:
    """The algorithm, and the preset and configuration fields or values that differ from what a
    run of that algorithm, teacher, preset and setting gets by default (``config.setting_config``,
    what ``experiments/run.py`` builds; so
    two variants of one algorithm can be told apart).  rho_rule is named only for the
    performance teacher (no other reads rho), level_rule only in level figures (``levels``)."""
    from . import checkpoint as CK
    from .config import setting_config
    c = cfg["config"]
    try:
        ref = setting_config(cfg["setting"], algo=c["algo"], teacher=c["teacher"], preset=c["preset"],
                             task=c["task"] if cfg["setting"] == "task_adapt" else None)
    except (ValueError, TypeError, KeyError):
        return c["algo"]
    ref_values = ref.values()
    diff = CK.config_differences(c, ref)
    parts = [] if c["preset"] == "default" else [f"{c['preset']} preset"]
    for k, (mine, _) in diff.items():
        if k in _NOT_IN_LABEL or (k == "rho_rule" and c["teacher"] != "performance") or \
                (k == "level_rule" and not levels):
            continue
        parts.append(f"{k}={_short(mine)}")
    for k, v in cfg.get("values", {}).items():
        if not np.isclose(v, float(getattr(ref_values, k)), rtol=1e-6):
            parts.append(f"{k}={_short(v)}")
    if cfg.get("init_reset"):
        parts.append(f"init_reset={'/'.join(cfg['init_reset'])}")
    return c["algo"] + (f" ({', '.join(parts)})" if parts else "")


def _short(v):
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return "/".join(_short(x) for x in v)
    return str(v)


def per_seed(rows: list, column: str) -> dict:
    """{seed: (requests [n], values [n])} in the order of the rows."""
    out = defaultdict(lambda: ([], []))
    for r in rows:
        x, y = out[int(r["seed"])]
        x.append(r["requests"])
        y.append(r[column])
    return {s: (np.array(x, float), np.array(y, float)) for s, (x, y) in sorted(out.items())}


def mean_curve(rows: list, column: str):
    """(requests [P], values [seeds, P]) over the evaluation points every seed reached (point i
    of each seed; its requests averaged)."""
    seeds = per_seed(rows, column)
    n = min(len(x) for x, _ in seeds.values())
    req = np.mean([x[:n] for x, _ in seeds.values()], 0)
    return req, np.array([y[:n] for _, y in seeds.values()])


def level_fractions(rows: list):
    """(requests [P], fractions [4, P]): the utterances of all seeds at each level between
    evaluation points, summed over seeds per point (not one series of all seeds' rows)."""
    counts = []
    req = None
    for k in LEVELS:
        req, v = mean_curve(rows, f"level_{k}")
        counts.append(v.sum(0))
    lv = np.array(counts)
    keep = lv.sum(0) > 0  # the request-0 point (and any point without utterances) has no fractions
    return req[keep], (lv / np.maximum(lv.sum(0, keepdims=True), 1))[:, keep]


def groups(runs: list[RunData]) -> dict:
    """{(setting, task, teacher): [runs]}; fil and frl runs join every teacher's group of their
    setting and task (and form their own where no other run has that setting and task)."""
    out = defaultdict(list)
    for r in runs:
        c = r.config["config"]
        if c["algo"] not in TEACHER_FREE:
            out[(r.config["setting"], c["task"], c["teacher"])].append(r)
    for r in runs:
        c = r.config["config"]
        if c["algo"] in TEACHER_FREE:
            keys = [k for k in list(out) if k[:2] == (r.config["setting"], c["task"])]
            for k in keys or [(r.config["setting"], c["task"], c["teacher"])]:
                out[k].append(r)
    return dict(sorted(out.items()))


def _experiment(run: RunData) -> tuple:
    """What makes two run folders seeds of one experiment: the learner (its label), setting,
    task, teacher, budget, evaluation schedule and --key (so the same evaluation layouts)."""
    c = run.config["config"]
    return (run.config["setting"], c["task"], c["teacher"], run.label, c["budget"], c["eval_every"],
            c["eval_layouts"], run.config.get("key", 0))


def merge_seeds(runs: list[RunData]) -> list[RunData]:
    """Runs of one experiment (``_experiment``) whose seeds were trained in separate folders
    (``experiments/run.py --first-seed``) as one RunData with all their rows, in the order of
    the first; ValueError if two of them hold the same seed."""
    out: dict = {}
    for r in runs:
        k = _experiment(r)
        if k not in out:
            out[k] = r
            continue
        have, new = {int(x["seed"]) for x in out[k].rows}, {int(x["seed"]) for x in r.rows}
        if have & new:
            raise ValueError(f"{out[k].folder!r} and {r.folder!r} are one experiment ({r.label}) and both hold "
                             f"seed(s) {sorted(have & new)}: give one of them another --first-seed, or leave one out")
        out[k] = out[k]._replace(folder=f"{out[k].folder}+{r.folder}", rows=out[k].rows + r.rows)
    return list(out.values())


def _requests_text(n) -> str:
    return f"{n / 1e6:g}M" if n >= 1e6 else f"{n / 1e3:g}K" if n >= 1e3 else f"{n:g}"


def _join(text: str, extra: list[str]) -> str:
    """A label with more parts: "ceil" + ["2M budget"] -> "ceil (2M budget)", "ceil (x=1)" ->
    "ceil (x=1, 2M budget)"."""
    if not extra:
        return text
    if text.endswith(")"):
        return f"{text[:-1]}, {', '.join(extra)})"
    return f"{text} ({', '.join(extra)})"


def distinct_parts(runs: list[RunData]) -> list[list[str]]:
    """What to add to each run's label so that no two runs of the list share one: runs of one
    learner that are different experiments (``_experiment``: e.g. a 600K run and its
    ``--extend`` to 2M) are told apart by their budget, then by their evaluation schedule, then
    by their key, each added only where labels still collide and it tells them apart."""
    parts = [[] for _ in runs]
    for part in (lambda c, r: f"{_requests_text(c['budget'])} budget",
                 lambda c, r: f"eval every {c['eval_every']:,} on {c['eval_layouts']}",
                 lambda c, r: f"key {r.config.get('key', 0)}"):
        same = defaultdict(list)
        for i, (r, p) in enumerate(zip(runs, parts)):
            same[_join(r.label, p)].append(i)
        for group in same.values():
            texts = [part(runs[i].config["config"], runs[i]) for i in group]
            if len(set(texts)) > 1:  # added only where it tells the colliding runs apart
                for i, t in zip(group, texts):
                    parts[i].append(t)
    return parts


def _split_label(text: str) -> tuple[str, list[str]]:
    """"ceil (a=1, b=2)" -> ("ceil", ["a=1", "b=2"])."""
    head, _, rest = text.partition(" (")
    return head, [p for p in rest[:-1].split(", ") if p] if rest.endswith(")") else []


def common_parts(labels: list[str]) -> tuple[list[str], list[str]]:
    """The labels without the parts every one of them has (two or more labels), and those parts
    in order: a figure's runs that all differ from today's defaults in one way (the committed
    runs of an earlier recipe) say it once, in the title, not in every legend entry."""
    split = [_split_label(t) for t in labels]
    if len(split) < 2:
        return labels, []
    common = [p for p in split[0][1] if all(p in parts for _, parts in split[1:])]
    return [_join(head, [p for p in parts if p not in common]) for head, parts in split], common
