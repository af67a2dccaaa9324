"""Figures of run folders: a run's own figures and comparisons across runs.

Everything here reads only a run folder's config.json and metrics.csv (through ``run_data``), so
every figure can be regenerated from committed folders.

  ``run_figures(folder)``          curves.png and levels.png of one run (written at its end)
  ``comparison_figures(folders)``  per (setting, task, teacher): success vs requests of every
                                   run in it (the seeds of one experiment, run as separate
                                   folders, as one run), and its utterance levels per run; fil and frl (whose
                                   curves do not depend on the teacher, SPEC 7b) are drawn in
                                   every teacher's panel of their setting and task
  ``efficiency_figure(folders)``   the teacher's effort per training episode against requests
"""
from __future__ import annotations

import os
import textwrap

import numpy as np

from .run_data import (LEVELS, TEACHER_FREE, RunData, _join, _requests_text, _split_label, common_parts,  # noqa: F401
                       distinct_parts, groups, label, level_fractions, load, mean_curve, merge_seeds,
                       per_seed, variants)

RUN_FIGURE_SIZE = (6.5, 4)  # inches, a run folder's curves.png and each panel of its levels.png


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


LEVEL_COLUMNS = 4  # level panels per row of a comparison figure
PANEL_FONT = 7  # points, the level panels' titles
LEGEND_INCHES = 0.35  # the strip below a comparison's level panels that holds their legend
PANEL_CHARS = 52  # characters per line of a level panel's title: a 7-point line this long fits a 3.3-inch panel


def panel_title(text: str) -> str:
    """A level panel's title broken at commas and spaces into lines of at most PANEL_CHARS
    characters (a long variant label, e.g. two replay fields, ran past its panel)."""
    return textwrap.fill(text, PANEL_CHARS, break_long_words=False)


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
