"""Figures of run folders: one module for a run's own figures and for comparisons across runs.

A run folder (``experiments/run.py``) holds config.json and metrics.csv; everything here reads
only those, so every figure can be regenerated from committed folders.

  ``run_figures(folder)``          curves.png and levels.png of one run (written at its end)
  ``comparison_figures(folders)``  per (setting, task, teacher): success vs requests of every
                                   run in it (the seeds of one experiment, run as separate
                                   folders, as one run), and its utterance levels per run; fil and frl (whose
                                   curves do not depend on the teacher, SPEC 7b) are drawn in
                                   every teacher's panel of their setting and task
  ``label(config_json)``           "algo" plus the CLI choices that differ from its defaults
"""
from __future__ import annotations

import csv
import json
import os
import textwrap
from collections import defaultdict
from typing import NamedTuple

import numpy as np

LEVELS = ("I", "II", "III", "IV")
TEACHER_FREE = ("fil", "frl")  # their curves do not depend on the teacher
RUN_FIGURE_SIZE = (6.5, 4)  # inches, a run folder's curves.png and each panel of its levels.png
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


_STYLES = ("-", (0, (6, 4)), (0, (1.5, 3)), (0, (8, 3, 2, 3)))  # one per run of a panel, so curves that coincide (all at 0.00) stay visible


def _success_axes(ax, runs: list[RunData], seeds_thin: bool):
    for i, run in enumerate(runs):
        req, val = mean_curve(run.rows, "eval_success")
        line, = ax.plot(req, val.mean(0), lw=2, ls=_STYLES[i % len(_STYLES)],
                        label=f"{run.label} ({val.shape[0]} seed{'s' * (val.shape[0] > 1)})")
        if val.shape[0] > 1:
            ax.fill_between(req, val.min(0), val.max(0), alpha=0.18, color=line.get_color())
        if seeds_thin:
            for x, y in per_seed(run.rows, "eval_success").values():
                ax.plot(x, y, lw=0.8, alpha=0.35, color=line.get_color())
    _requests_axis(ax)
    ax.set_ylabel("success on unseen layouts")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)


def _column_axes(ax, runs: list[RunData], column: str, ylabel: str):
    """Each run's mean over seeds of a metrics.csv ``column`` against requests, its min-max band;
    the points where no seed has a value (the request-0 row of a per-episode column) left out."""
    for i, run in enumerate(runs):
        req, val = mean_curve(run.rows, column)
        keep = ~np.isnan(val).all(0)
        req, val = req[keep], val[:, keep]
        with np.errstate(invalid="ignore"):
            line, = ax.plot(req, np.nanmean(val, 0), lw=2, ls=_STYLES[i % len(_STYLES)],
                            label=f"{run.label} ({val.shape[0]} seed{'s' * (val.shape[0] > 1)})")
            if val.shape[0] > 1:
                ax.fill_between(req, np.nanmin(val, 0), np.nanmax(val, 0), alpha=0.18, color=line.get_color())
    _requests_axis(ax)
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)


def efficiency_figure(folders: list[str], path: str, title: str) -> str:
    """SPEC 7c's "progressively efficient" picture: the teacher's effort per training episode
    (cost, and feedback requests) against requests, and unseen success beside them, one curve
    per run (the seeds of one experiment in several folders as one, ``merge_seeds``), on one
    axis per measure; written to ``path``, which is returned."""
    plt = _plt()
    runs = [r for r in merge_seeds([v for f in folders for v in variants(load(f))]) if r.rows]
    parts = distinct_parts(runs)
    runs = [r._replace(label=_join(r.label, p)) for r, p in zip(runs, parts)]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    _column_axes(axes[0], runs, "cost_per_episode", "teacher's cost per training episode")
    _column_axes(axes[1], runs, "requests_per_episode", "feedback requests per training episode")
    _success_axes(axes[2], runs, seeds_thin=False)
    handles, names = axes[0].get_legend_handles_labels()
    ncol = 1 if max(map(len, names), default=0) > 95 else min(2, len(names))  # long labels: one column, inside the width
    fig.legend(handles, names, loc="lower center", ncol=ncol, fontsize=7, frameon=False)
    fig.suptitle(textwrap.fill(f"{title} (band: min-max over seeds)", 160), fontsize=9)
    rows = -(-len(names) // ncol)  # the legend's, 0.16 inch each below the panels
    fig.set_figheight(max(4.2, 3.6 + 0.16 * rows))  # the panels keep their height as the legend grows
    fig.tight_layout(rect=(0, (0.15 + 0.16 * rows) / fig.get_figheight(), 1, 0.95))
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _levels_axes(ax, run: RunData) -> bool:
    """Draw the level fractions of ``run``; False (and a note) where it uttered nothing (frl)."""
    req, frac = level_fractions(run.rows)
    if len(req):
        ax.stackplot(req, frac, labels=[f"level {k}" for k in LEVELS], alpha=0.85)
    else:
        ax.text(0.5, 0.5, "no utterances", ha="center", va="center", transform=ax.transAxes)
    ax.set_ylim(0, 1)
    _requests_axis(ax)
    return bool(len(req))


def _requests_axis(ax):
    """The x axis in feedback requests, ticks written 150K / 1.5M, at most 5 of them."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator
    ax.set_xlabel("feedback requests")
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: _requests_text(x) if x > 0 else "0"))


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def run_figures(folder: str, title: str | None = None) -> list[str]:
    """curves.png (success per seed, mean and min-max band) and levels.png (fractions per level
    between evaluation points, all seeds together) of one run folder."""
    plt = _plt()
    run = load(folder)
    runs = variants(run)
    c = run.config["config"]
    title = title or f"{run.config['setting']}: {c['algo']}, {c['teacher']} teacher, {c['task']}"
    fig, ax = plt.subplots(figsize=RUN_FIGURE_SIZE)
    _success_axes(ax, runs, seeds_thin=len(runs) == 1)
    if any(len({int(r["seed"]) for r in v.rows}) > 1 for v in runs):  # what the band is
        title += "\n(line: mean over seeds, band: min-max" + (", thin lines: each seed)" if len(runs) == 1 else ")")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths = [os.path.join(folder, "curves.png"), os.path.join(folder, "levels.png")]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(1, len(runs), figsize=(RUN_FIGURE_SIZE[0] * len(runs), RUN_FIGURE_SIZE[1]), squeeze=False)
    for ax, r in zip(axes[0], runs):
        if _levels_axes(ax, r):
            ax.legend(loc="upper left", fontsize=8)
        ax.set_title(f"utterance levels: {label(r.config, levels=True)}", fontsize=9)
    axes[0][0].set_ylabel("fraction of utterances")
    fig.tight_layout()
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths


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


LEVEL_COLUMNS = 4  # level panels per row of a comparison figure
PANEL_FONT = 7  # points, the level panels' titles
LEGEND_INCHES = 0.35  # the strip below a comparison's level panels that holds their legend
PANEL_CHARS = 52  # characters per line of a level panel's title: a 7-point line this long fits a 3.3-inch panel


def panel_title(text: str) -> str:
    """A level panel's title broken at commas and spaces into lines of at most PANEL_CHARS
    characters (a long variant label, e.g. two replay fields, ran past its panel)."""
    return textwrap.fill(text, PANEL_CHARS, break_long_words=False)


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


def comparison_figures(folders: list[str], out: str, name: str | None = None, labels: str = "recipe",
                       note: str | None = None) -> list[str]:
    """success_<setting>_<task>_<teacher>.png and levels_<...>.png for each group of the run
    folders (``groups``; the seeds of one experiment in several folders drawn as one run,
    ``merge_seeds``), each file name led by ``name_`` where a ``name`` (the question a figure of
    variants answers) is given; returns the paths written.  ``labels``: 'recipe' (the algorithm
    and what differs from today's defaults, the parts every run shares said once in the title) or
    'algorithm' (the algorithm alone: panels of each learner at its runs' recipe, which ``note``,
    added to the titles, names)."""
    if labels not in ("recipe", "algorithm"):
        raise ValueError(f"labels must be 'recipe' or 'algorithm', got {labels!r}")
    lead = f"{name}_" if name else ""
    plt = _plt()
    runs = merge_seeds([v for f in folders for v in variants(load(f))])
    runs = [r for r in runs if r.rows]
    os.makedirs(out, exist_ok=True)
    written = []
    for (setting, task, teacher), rs in groups(runs).items():
        rs = sorted(rs, key=lambda r: (r.config["config"]["algo"], r.label))
        if labels == "algorithm":
            rs = [r._replace(label=r.config["config"]["algo"]) for r in rs]
        parts = distinct_parts(rs)
        shown, common = common_parts([_join(r.label, p) for r, p in zip(rs, parts)])
        rs = [r._replace(label=t) for r, t in zip(rs, shown)]
        said = "; ".join(x for x in (note, f"every run: {', '.join(common)}" if common else None) if x)
        tag = f"{setting}_{task}_{teacher}"
        fig, ax = plt.subplots(figsize=(7.5, 4.5))
        _success_axes(ax, rs, seeds_thin=False)
        title = f"{setting}: {task}, {teacher} teacher (band: min-max over seeds)"
        ax.set_title(textwrap.fill(f"{title}; {said}" if said else title, 95), fontsize=9 if said else None)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)  # below: never over a curve
        fig.tight_layout()
        written.append(os.path.join(out, f"{lead}success_{tag}.png"))
        fig.savefig(written[-1], dpi=110, bbox_inches="tight")
        plt.close(fig)
        talkers = [r for r in rs if r.config["config"]["algo"] != "frl"]
        if not talkers:
            continue
        # one panel per run, LEVEL_COLUMNS to a row (a row of 9 panels is unreadable)
        ncol = min(LEVEL_COLUMNS, len(talkers))
        nrow = -(-len(talkers) // ncol)
        # never narrower than a run folder's own levels.png (one 3.3-inch panel clipped its title)
        width = max(3.3 * ncol, RUN_FIGURE_SIZE[0])
        fig, grid = plt.subplots(nrow, ncol, figsize=(width, 3.4 * nrow + LEGEND_INCHES), squeeze=False)
        axes = list(grid.flat)
        drawn = [_levels_axes(ax, r) for ax, r in zip(axes, talkers)]
        for ax, (r, p) in zip(axes, [(r, p) for r, p in zip(rs, parts) if r.config["config"]["algo"] != "frl"]):
            own = r.label if labels == "algorithm" else \
                _join(*(lambda h, ps: (h, [x for x in ps if x not in common]))(*_split_label(label(r.config, levels=True))))
            ax.set_title(panel_title(_join(own, p)), fontsize=PANEL_FONT)
        for ax in axes[len(talkers):]:
            ax.set_visible(False)
        for row in grid:
            row[0].set_ylabel("fraction of utterances")
        if any(drawn):  # one legend, below the panels (inside one it covers the top of the fractions)
            handles, names = axes[drawn.index(True)].get_legend_handles_labels()
            fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=7, frameon=False)
        fig.suptitle(textwrap.fill(f"utterance levels: {setting}, {task}, {teacher} teacher" + (f"; {said}" if said else ""),
                                   int(width * 14)), fontsize=9)
        fig.tight_layout(rect=(0, LEGEND_INCHES / fig.get_figheight(), 1, 1))
        written.append(os.path.join(out, f"{lead}levels_{tag}.png"))
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)
    return written
