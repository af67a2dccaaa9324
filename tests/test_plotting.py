"""ceil_jax.plotting on hand-written run folders: labels name what differs from the CLI's
defaults, a run's levels are summed over its seeds per evaluation point, fil and frl join every
teacher's panel, and the figures are written."""
import os

import numpy as np
import pytest

from ceil_jax import plotting as PL
from cli_helpers import write_run_folder as _folder


def _rows(seeds, points, success=lambda s, i: 0.1 * i, levels=lambda s, i: (1, 0, 0, 0)):
    out = []
    for i in range(points):
        for s in range(seeds):
            lv = levels(s, i)
            out.append({"seed": s, "requests": 1000 * i + s, "eval_success": success(s, i),
                        **{f"level_{k}": lv[j] for j, k in enumerate(PL.LEVELS)}})
    return out


def test_labels_name_the_choices_that_differ_from_the_defaults(tmp_path):
    plain = PL.load(_folder(tmp_path / "a", ["--algo", "ceil"], _rows(1, 2)))
    assert plain.label == "ceil"
    odd = PL.load(_folder(tmp_path / "b", ["--algo", "ceil", "--replay-ratio", "4", "--batch-size", "96",
                                           "--cost-wrong", "0.1", "--budget", "5000"], _rows(1, 2)))
    assert odd.label == "ceil (batch_size=96, replay_ratio=4, cost_wrong=0.1)"  # the budget is not a variant
    paper = PL.load(_folder(tmp_path / "c", ["--algo", "hil", "--preset", "paper"], _rows(1, 2)))
    assert paper.label.startswith("hil (paper preset")
    # rho_rule only matters to the performance teacher; level_rule only to the level figures
    old = ["--rho-rule", "pops", "--level-rule", "depth"]
    top = PL.load(_folder(tmp_path / "d", ["--algo", "ceil", *old], _rows(1, 2)))
    assert top.label == "ceil" and PL.label(top.config, levels=True) == "ceil (level_rule=depth)"
    perf = PL.load(_folder(tmp_path / "e", ["--algo", "ceil", "--teacher", "performance", *old], _rows(1, 2)))
    assert perf.label == "ceil (rho_rule=pops)"
    # an adaptation that started rho afresh (--init-reset, recorded in config.json) is another variant
    assert PL.label(perf.config | {"init_reset": ["rho"]}) == "ceil (rho_rule=pops, init_reset=rho)"
    assert PL.label(perf.config | {"init_reset": []}) == "ceil (rho_rule=pops)"
    # an adaptation run is labelled against the adaptation's defaults (it was bare "ceil" whatever it
    # changed, since the defaults were looked up without an --init)
    adapt = ["--algo", "ceil", "--setting", "env_adapt", "--init", "some.npz"]
    assert PL.load(_folder(tmp_path / "f", adapt, _rows(1, 2))).label == "ceil"
    odd = PL.load(_folder(tmp_path / "g", adapt + ["--target-every", "100"], _rows(1, 2)))
    assert odd.label == "ceil (target_every=100)"
    assert PL.label(odd.config | {"init_reset": ["rho"]}) == "ceil (target_every=100, init_reset=rho)"


def test_levels_are_summed_over_seeds_at_each_evaluation_point(tmp_path):
    # seed 0 utters only level I, seed 1 only level IV, 3 and 1 utterances per point: 3/4 and 1/4
    rows = _rows(2, 4, levels=lambda s, i: (0, 0, 0, 0) if i == 0 else (3, 0, 0, 0) if s == 0 else (0, 0, 0, 1))
    req, frac = PL.level_fractions(rows)
    np.testing.assert_allclose(req, [1000.5, 2000.5, 3000.5])  # the request-0 point has no utterances
    np.testing.assert_allclose(frac, [[0.75] * 3, [0] * 3, [0] * 3, [0.25] * 3])
    req, val = PL.mean_curve(rows, "eval_success")
    assert val.shape == (2, 4)
    np.testing.assert_allclose(val.mean(0), [0.0, 0.1, 0.2, 0.3])


def test_fil_and_frl_join_every_teachers_panel_and_figures_are_written(tmp_path):
    folders = [_folder(tmp_path / n, argv, _rows(2, 3)) for n, argv in [
        ("ceil_perf", ["--algo", "ceil", "--teacher", "performance"]),
        ("ceil_lang", ["--algo", "ceil", "--teacher", "language"]),
        ("fil", ["--algo", "fil"]), ("frl", ["--algo", "frl"])]]
    runs = [PL.load(f) for f in folders]
    g = PL.groups(runs)
    assert sorted(g) == [("scratch", "bake_pork", "language"), ("scratch", "bake_pork", "performance")]
    for rs in g.values():
        assert sorted(r.config["config"]["algo"] for r in rs) == ["ceil", "fil", "frl"]
    written = PL.comparison_figures(folders, str(tmp_path / "figs"))
    assert sorted(os.path.basename(p) for p in written) == [
        "levels_scratch_bake_pork_language.png", "levels_scratch_bake_pork_performance.png",
        "success_scratch_bake_pork_language.png", "success_scratch_bake_pork_performance.png"]
    assert all(os.path.getsize(p) > 1000 for p in written)
    assert PL.run_figures(folders[0]) == [os.path.join(folders[0], "curves.png"), os.path.join(folders[0], "levels.png")]
    with pytest.raises(ValueError, match="not a complete run folder"):
        PL.load(str(tmp_path / "nothing"))


def test_a_run_without_utterances_draws_its_levels_without_a_warning(tmp_path):
    import warnings
    folder = _folder(tmp_path / "frl", ["--algo", "frl"], _rows(1, 3, levels=lambda s, i: (0, 0, 0, 0)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PL.run_figures(folder)


def test_the_seeds_of_one_experiment_in_separate_folders_are_one_run(tmp_path):
    """Folders of one experiment (``--first-seed``: seed 0 in one, seed 1 in another) merge into
    one run of both seeds; another budget or algorithm stays apart; a seed held twice is refused."""
    def seeded(s, success):
        return [r | {"seed": s} for r in _rows(1, 3, success=lambda _, i: success * i)]
    a = PL.load(_folder(tmp_path / "s0", ["--algo", "ceil"], seeded(0, 0.1)))
    b = PL.load(_folder(tmp_path / "s1", ["--algo", "ceil"], seeded(1, 0.3)))
    longer = PL.load(_folder(tmp_path / "long", ["--algo", "ceil", "--budget", "600000"], seeded(1, 0.2)))
    other = PL.load(_folder(tmp_path / "ahil", ["--algo", "ahil"], seeded(1, 0.2)))
    runs = PL.merge_seeds([a, longer, b, other])
    assert [r.folder for r in runs] == [f"{a.folder}+{b.folder}", longer.folder, other.folder]
    req, val = PL.mean_curve(runs[0].rows, "eval_success")
    np.testing.assert_allclose(val, [[0, 0.1, 0.2], [0, 0.3, 0.6]])
    np.testing.assert_allclose(req, [0, 1000, 2000])
    again = PL.load(_folder(tmp_path / "s0_again", ["--algo", "ceil"], seeded(0, 0.5)))
    with pytest.raises(ValueError, match=r"both hold seed\(s\) \[0\]"):
        PL.merge_seeds([a, b, again])
    written = PL.comparison_figures([a.folder, b.folder], str(tmp_path / "figs"))
    assert len(written) == 2 and all(os.path.getsize(p) > 1000 for p in written)


def test_runs_of_one_learner_that_are_different_experiments_get_distinct_labels(tmp_path):
    """A 600K run and its extension to 2M (one label, two experiments) are told apart by budget
    in the legend; another eval schedule by that; the same label with nothing else differing
    (a key) by the key; a label no other run has stays as it is."""
    runs = [PL.load(_folder(tmp_path / n, argv, _rows(1, 2))) for n, argv in [
        ("short", ["--algo", "ceil", "--budget", "600000"]),
        ("long", ["--algo", "ceil", "--budget", "2000000"]),
        ("odd", ["--algo", "ceil", "--budget", "2000000", "--eval-every", "50000", "--cost-wrong", "0.1"]),
        ("odd_k", ["--algo", "ceil", "--budget", "2000000", "--eval-every", "50000", "--cost-wrong", "0.1"]),
        ("hil", ["--algo", "hil", "--budget", "600000"])]]
    runs[3].config["key"] = 3  # (config.json's key, which write_run_folder leaves out: 0)
    labels = [PL._join(r.label, p) for r, p in zip(runs, PL.distinct_parts(runs))]
    assert labels == ["ceil (600K budget)", "ceil (2M budget)", "ceil (cost_wrong=0.1, key 0)",
                      "ceil (cost_wrong=0.1, key 3)", "hil"]
    written = PL.comparison_figures([r.folder for r in runs[:2]], str(tmp_path / "figs"))
    assert len(written) == 2


def test_level_panels_wrap_four_to_a_row_and_ticks_read_as_requests(tmp_path):
    """Five talking runs of one panel: two rows of level panels (four, then one), the unused
    three hidden; the request axis's ticks written in K, as the docs' figures quote budgets."""
    import matplotlib.image as mpimg
    variants = [["--algo", a] for a in ("ceil", "ahil", "hil", "fil")] + [["--algo", "ceil", "--replay-ratio", "4"]]
    folders = [_folder(tmp_path / f"r{i}", argv, _rows(1, 3)) for i, argv in enumerate(variants)]
    written = PL.comparison_figures(folders, str(tmp_path / "figs"))
    levels = [p for p in written if os.path.basename(p).startswith("levels_")]
    height, width = mpimg.imread(levels[0]).shape[:2]
    cols = PL.LEVEL_COLUMNS
    assert (width, height) == (round(3.3 * cols * 110), round((3.4 * 2 + PL.LEGEND_INCHES) * 110))  # figsize x dpi 110
    plt = PL._plt()
    fig, ax = plt.subplots()
    ax.plot([0, 600_000], [0, 1])
    PL._requests_axis(ax)
    fig.canvas.draw()
    ticks = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    plt.close(fig)
    assert "600K" in ticks and all(t == "0" or t.endswith("K") for t in ticks), ticks


def test_a_long_level_panel_title_is_wrapped_to_fit_its_panel(tmp_path):
    """A variant with two replay fields (research/runs' 1M ring: 1500000 and 0.666667/...) makes a
    label of ~65 characters: its level panel's title is broken into lines, each no wider than the
    panel it names, and the text is unchanged but for the breaks."""
    argv = ["--algo", "ceil", "--replay-capacity", "1500000", "--set", "replay_split=(0.666667,0.266667,0.066666)"]
    text = PL.load(_folder(tmp_path / "r", argv, _rows(1, 2))).label
    assert len(text) > PL.PANEL_CHARS, text
    wrapped = PL.panel_title(text)
    assert wrapped.replace("\n", " ") == text and wrapped.count("\n") >= 1
    plt = PL._plt()
    fig, grid = plt.subplots(1, PL.LEVEL_COLUMNS, figsize=(3.3 * PL.LEVEL_COLUMNS, 3.4), squeeze=False)
    titles = [ax.set_title(PL.panel_title(text), fontsize=PL.PANEL_FONT) for ax in grid.flat]
    fig.tight_layout()
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    panel = fig.get_figwidth() * fig.dpi / PL.LEVEL_COLUMNS  # each panel's share of the width
    widths = [t.get_window_extent(renderer).width for t in titles]
    plt.close(fig)
    assert max(widths) <= panel, (widths, panel)
    flat_wide = len(text) * widths[0] / max(len(line) for line in PL.panel_title(text).split("\n"))
    assert flat_wide > panel  # unwrapped, it would not have fitted (so the check can fail)


def _drawn_figures(monkeypatch):
    """The figures saved from here on and the renderer that drew them (their texts' extents), by
    file name."""
    from matplotlib.figure import Figure
    saved, real = {}, Figure.savefig

    def keep(fig, path, *a, **k):
        real(fig, path, *a, **k)
        saved[os.path.basename(str(path))] = fig, fig.canvas.get_renderer()
    monkeypatch.setattr(Figure, "savefig", keep)
    return saved


def test_one_runs_comparison_levels_figure_is_as_wide_as_its_own_and_keeps_its_title_and_plot(tmp_path, monkeypatch):
    """plot.py on one run drew a 363-px levels figure whose title was clipped ("tterance levels:
    ...") and whose legend covered the top of the plot: it is at least as wide as the run folder's
    own levels.png, its title lies inside it, and its legend outside every panel."""
    import matplotlib.image as mpimg
    saved = _drawn_figures(monkeypatch)
    folder = _folder(tmp_path / "stick", ["--algo", "hil", "--task", "make_stick"],
                     _rows(2, 3, levels=lambda s, i: (3, 1, 1, 1)))
    own = PL.run_figures(folder)[1]
    written = PL.comparison_figures([folder], str(tmp_path / "figs"))
    levels, = [p for p in written if os.path.basename(p).startswith("levels_")]
    assert mpimg.imread(levels).shape[1] >= mpimg.imread(own).shape[1] >= 700
    fig, renderer = saved[os.path.basename(levels)]
    box = fig.bbox
    title = fig._suptitle.get_window_extent(renderer)
    assert fig._suptitle.get_text().startswith("utterance levels: scratch, make_stick, top_down teacher")
    assert box.x0 <= title.x0 and title.x1 <= box.x1 and title.y1 <= box.y1, (title, box)
    legend, = fig.legends
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert panels and not any(legend.get_window_extent(renderer).overlaps(ax.get_window_extent(renderer))
                               for ax in panels)


def test_a_runs_curves_say_what_their_band_is(tmp_path, monkeypatch):
    """docs/usage.md said curves.png shows mean +/- std, it drew a min-max band, and the figure
    did not say which: its title says so (where there is a band: several seeds)."""
    saved = _drawn_figures(monkeypatch)
    two = _folder(tmp_path / "two", ["--algo", "ceil"], _rows(2, 3))
    PL.run_figures(two)
    assert "band: min-max" in saved["curves.png"][0].axes[0].get_title()
    one = _folder(tmp_path / "one", ["--algo", "ceil"], _rows(1, 3))
    PL.run_figures(one)
    assert "band" not in saved["curves.png"][0].axes[0].get_title()  # one seed: no band drawn
    usage = open(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "usage.md")).read()
    assert "mean +/- std" not in usage and "min-max, as its title says" in usage


def test_the_efficiency_figure_draws_each_runs_mean_effort_per_episode_against_requests(tmp_path, monkeypatch):
    """SPEC 7c's headline figure: per run, the mean over seeds of cost and of requests per
    training episode at each evaluation point (the request-0 row, which has no episodes, left
    out), with the min-max band, and unseen success beside them; one legend entry per run."""
    saved = _drawn_figures(monkeypatch)

    def rows(scale):
        out = _rows(2, 3)
        for r in out:
            i, s = r["requests"] // 1000, r["seed"]
            r["cost_per_episode"] = "" if i == 0 else scale * (i + s)
            r["requests_per_episode"] = "" if i == 0 else 10 * i + s
        return out

    ceil = _folder(tmp_path / "ceil", ["--algo", "ceil"], rows(0.1))
    hil = _folder(tmp_path / "hil", ["--algo", "hil"], rows(0.3))
    path = PL.efficiency_figure([ceil, hil], str(tmp_path / "figs" / "eff.png"), "make_stick, top-down teacher")
    assert os.path.exists(path)
    fig = saved["eff.png"][0]
    cost, requests, success = fig.axes[:3]
    by_label = {ln.get_label(): ln for ln in cost.lines}
    np.testing.assert_allclose(by_label["ceil (2 seeds)"].get_xdata(), [1000.5, 2000.5])
    np.testing.assert_allclose(by_label["ceil (2 seeds)"].get_ydata(), [0.15, 0.25])  # 0.1 x mean(i, i + 1)
    np.testing.assert_allclose(by_label["hil (2 seeds)"].get_ydata(), [0.45, 0.75])
    np.testing.assert_allclose(requests.lines[0].get_ydata(), [10.5, 20.5])
    np.testing.assert_allclose(success.lines[0].get_ydata(), [0.0, 0.1, 0.2])
    assert len(cost.collections) == 2  # a band per run of two seeds
    legend, = fig.legends
    assert [t.get_text() for t in legend.get_texts()] == ["ceil (2 seeds)", "hil (2 seeds)"]


def test_the_parts_every_label_shares_are_said_once():
    """A figure whose runs all differ from today's defaults in one way (the committed runs of an
    earlier recipe) names that in its title, not in each legend entry; one run keeps its label."""
    assert PL.common_parts(["ceil (a=1, b=2)", "hil (a=1)", "ahil (c=3, a=1)"]) == (["ceil (b=2)", "hil", "ahil (c=3)"],
                                                                                  ["a=1"])
    assert PL.common_parts(["ceil (a=1)", "hil"]) == (["ceil (a=1)", "hil"], [])
    assert PL.common_parts(["ceil (a=1)"]) == (["ceil (a=1)"], [])
    with pytest.raises(ValueError, match="labels must be 'recipe' or 'algorithm'"):
        PL.comparison_figures([], "nowhere", labels="algo")
