"""Helpers for tests that drive experiments/run.py's main (``experiment.main``) with a tiny
configuration, shared by the test_cli_*.py modules and test_train.py (where the CLI run of each
algorithm reuses the trainer that the tiny-budget test compiled: the same program)."""
import csv
import json
import os

from ceil_jax import checkpoint as CK
from ceil_jax import cli as CLI
from ceil_jax import run_folder as RF
from ceil_jax import experiment as EX

# heldout_states 64 (default 1,024): the held-out accuracy's forward pass over 1,024 states took
# ~1.2 s per evaluation at the tests' XLA flags, a quarter of a tiny CLI run's time once compiled
HELDOUT = "heldout_states=64"
TINY = ["--worlds", "4", "--chunk", "8", "--batch-size", "16", "--replay-capacity", "4096", "--eval-layouts", "4",
        "--seeds", "1", "--quiet", "--set", HELDOUT]
OUTPUTS = ("config.json", "metrics.csv", "summary.json", "curves.png", "levels.png", "checkpoints")


def run_cli(*args, quiet=True):
    """``experiment.main`` on ``args`` plus TINY (whose ``--seeds 1`` yields to a ``--seeds`` in
    ``args``, and whose ``--set`` pair joins a ``--set`` in ``args``; ``quiet=False`` leaves out
    its ``--quiet``)."""
    tiny = list(TINY) if quiet else [a for a in TINY if a != "--quiet"]
    args = list(args)
    if "--seeds" in args:
        i = tiny.index("--seeds")
        del tiny[i:i + 2]
    if "--set" in args:  # one --set (a second would replace the first): TINY's pair joins the test's
        i = tiny.index("--set")
        del tiny[i:i + 2]
        args.insert(args.index("--set") + 1, HELDOUT)
    return EX.main(args + tiny)


def check_outputs(out, budget):
    """Every output of a run folder exists; metrics.csv has the columns and spans the budget;
    summary.json and config.json hold what a user reads first.  Returns (rows, config.json)."""
    for name in OUTPUTS:
        assert os.path.exists(os.path.join(out, name)), name
    with open(os.path.join(out, "metrics.csv")) as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == RF.METRIC_COLUMNS
        rows = list(reader)
    assert rows and float(rows[0]["requests"]) == 0 and float(rows[-1]["requests"]) == budget  # exactly: SPEC 7b
    summ = json.load(open(os.path.join(out, "summary.json")))
    assert 0.0 <= summ["final_success"]["mean"] <= 1.0 and summ["compile_s"] > 0
    cfg = json.load(open(os.path.join(out, "config.json")))
    assert cfg["versions"]["jax"] and cfg["config"]["budget"] == budget
    assert cfg["versions"]["ceil_jax_commit"] == RF.source_commit()  # the checkout the run came from (or None)
    return rows, cfg


def snapshot_files(folder):
    """{path: bytes} of every file under ``folder`` (to show that a refused command touched nothing)."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            out[p] = open(p, "rb").read()
    return out


def write_run_folder(path, argv, rows):
    """A run folder whose config.json is what experiments/run.py writes for ``argv``."""
    config, values, opts = CLI.build(CLI.parser().parse_args(argv))
    os.makedirs(path)
    json.dump({"config": CK.config_dict(config), "values": values.as_dict(),
               "setting": opts["setting"]}, open(os.path.join(path, "config.json"), "w"))
    with open(os.path.join(path, "metrics.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=RF.METRIC_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in RF.METRIC_COLUMNS})
    return str(path)
