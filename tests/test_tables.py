"""ceil_jax.tables and experiments/run_table.py on a hand-written run folder: every column is the
value computed here by hand from the rows."""
import importlib.util
import math
import os

from ceil_jax import plotting as PL
from ceil_jax import tables as TB
from cli_helpers import write_run_folder

def _script(name):
    """A script of experiments/ as a module."""
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", f"{name}.py")
    spec = importlib.util.spec_from_file_location(f"experiments_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# two seeds, three evaluation points; seed 0 reaches 0.5 at 2,000 requests and never 0.7, seed 1
# reaches 0.5 and 0.7 at 1,001 and then falls back
SUCCESS = {0: (0.0, 0.2, 0.6), 1: (0.1, 0.7, 0.4)}


def _rows():
    rows = []
    for i in range(3):
        for s in (0, 1):
            rows.append({"seed": s, "requests": 1000 * i + s, "eval_success": SUCCESS[s][i],
                         "requests_per_episode": 50.0 + s, "cost_per_episode": 2.0 + i,
                         "live_accuracy": 0.5 + 0.1 * s, "instructive_requests": 30 + i, "evaluative_requests": 10,
                         "level_I": 6, "level_II": 2, "level_III": 1 + s, "level_IV": 1,
                         "rho_bake_pork": 0.25 * i, "rho_get_wood": 0.9, "rho_get_iron": 0.3})
    return rows


def test_the_table_of_a_run_is_its_rows_computed_by_hand(tmp_path, capsys):
    folder = write_run_folder(tmp_path / "run", ["--algo", "ceil", "--teacher", "performance"], _rows())
    table = TB.run_table(PL.load(folder))
    assert [r["seed"] for r in table] == [0, 1]
    s0, s1 = table
    assert (s0["requests"], s0["final_success"], s0["best_success"]) == (2000, 0.6, 0.6)
    # the first point is at request 0 only for seed 0 (seed s's rows sit at 1,000 i + s)
    assert s0["start_success"] == 0.0 and math.isnan(s1["start_success"])
    assert (s0["requests_to_50"], s0["requests_to_70"]) == (2000, None)
    assert (s1["requests"], s1["final_success"], s1["best_success"]) == (2001, 0.4, 0.7)
    assert (s1["requests_to_50"], s1["requests_to_70"]) == (1001, 1001)
    # the last evaluation point's interval
    assert (s0["requests_per_episode"], s0["cost_per_episode"], s1["live_accuracy"]) == (50.0, 4.0, 0.6)
    assert math.isclose(s0["evaluative_share"], 10 / 42)
    assert [s0[f"level_{k}"] for k in PL.LEVELS] == [0.6, 0.2, 0.1, 0.1]
    assert [s1[f"level_{k}"] for k in PL.LEVELS] == [6 / 11, 2 / 11, 2 / 11, 1 / 11]
    # rho of the tasks of the main task's tree only (get_iron is known, not in the tree)
    assert s0["rho_bake_pork"] == 0.5 and s0["rho_get_wood"] == 0.9 and "rho_get_iron" not in s0
    text = TB.markdown([PL.load(folder)])
    name = f"`{os.path.basename(os.path.normpath(folder))}`: ceil"  # the folder and the label
    assert f"| {name} | scratch bake_pork performance | 0 | 2,000 | 0.00 | 0.60 | 0.60 | 2,000 | never |" in text
    assert f"| {name} | scratch bake_pork performance | 1 | 2,001 | - | 0.40 | 0.70 | 1,001 | 1,001 |" in text
    # mean of 2,000 and 2,001 rounds to 2,000; seed 1 has no request-0 point, so no mean start;
    # final and best with their min-max over the seeds; 50% reached by both (mean 1,500.5 rounds
    # to 1,500), 70% by one of the two
    assert f"| {name} | scratch bake_pork performance | mean | 2,000 | - | 0.50 (0.40-0.60) | 0.65 (0.60-0.70) | 1,500 | " \
        "1/2 seeds | 50.50 | 4.00 | 0.55 |" in text
    main = _script("run_table").main
    assert main([folder]) == 0 and capsys.readouterr().out == text
    assert main([str(tmp_path / "missing")]) == 2 and "not a complete run folder" in capsys.readouterr().err
    # the same seeds of one experiment in two folders: one line naming both, not a traceback
    twin = write_run_folder(tmp_path / "twin", ["--algo", "ceil", "--teacher", "performance"], _rows())
    assert main([folder, twin]) == 2 and "both hold seed(s) [0, 1]" in capsys.readouterr().err


def test_seeds_in_separate_folders_are_one_experiment_and_teachers_are_told_apart(tmp_path):
    rows = _rows()
    argv = ["--algo", "ceil", "--teacher", "performance"]
    both = TB.markdown([PL.load(write_run_folder(tmp_path / "both", argv, rows))])
    s0 = write_run_folder(tmp_path / "s0", argv, [r for r in rows if r["seed"] == 0])
    s1 = write_run_folder(tmp_path / "s1", argv + ["--first-seed", "1"], [r for r in rows if r["seed"] == 1])
    # the later seed's folder first: the rows still come out by seed, with one mean row
    split = TB.markdown([PL.load(s1), PL.load(s0)])
    assert split.replace("`s0` + `s1`", "`both`") == both and split.count("| mean |") == 1
    # hil with the top-down teacher is another experiment, ordered before nothing of ceil's: by
    # teacher first (performance < top_down), then algorithm
    td = write_run_folder(tmp_path / "td", ["--algo", "hil"], rows)
    text = TB.markdown([PL.load(td), PL.load(s0), PL.load(s1)])
    lines = [l for l in text.split("\n\n")[0].splitlines()[2:]]
    assert [l.split(" | ")[1:3] for l in lines] == \
        [["scratch bake_pork performance", "0"], ["scratch bake_pork performance", "1"],
         ["scratch bake_pork performance", "mean"], ["scratch bake_pork top_down", "0"],
         ["scratch bake_pork top_down", "1"], ["scratch bake_pork top_down", "mean"]]
