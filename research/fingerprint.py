"""Bit-for-bit fingerprints of tiny training runs, for behaviour-preserving restructures.

Runs the tiny runs of issue 23 (each algorithm; ceil with 2 lanes and the performance teacher;
hil with the language teacher) through the public API and prints one JSON line per run: the
sha256 of every leaf of the learner (parameters, target, optimizer, protocol state, replay) and
of its metric rows (wall-clock columns left out).  Run it before and after a change and compare:

    python research/fingerprint.py > before.jsonl      # on the old commit (e.g. a worktree)
    python research/fingerprint.py > after.jsonl
    python research/fingerprint.py --compare before.jsonl after.jsonl

research/results/restructure_23/ holds the fingerprints of issue 23's restructure (commit
e410269 against the restructured tree): every leaf and metric row identical.

Compare fingerprints taken on one machine in one session (the old commit in a worktree): in
session 14 the tiny ceil run of today's tree (no change to the trainer's arithmetic since)
matched session 13's committed fingerprint in every integer leaf (the protocol state, the
replay, the counters) but not in 153 floating-point leaves (parameters, target, optimizer) nor in
the metric rows' losses; why (the machine's floating-point code, or something else) is not
established.
research/results/named_stats_23/ holds the session-14 pair (identical).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys

RUNS = {  # name -> Config fields (a tiny budget; every run chunk, update and evaluation path taken)
    "ceil": dict(algo="ceil"),
    "ahil": dict(algo="ahil"),
    "hil": dict(algo="hil"),
    "fil": dict(algo="fil"),
    "frl": dict(algo="frl"),
    "ceil_perf_2lanes": dict(algo="ceil", teacher="performance", seeds=2),
    "hil_language": dict(algo="hil", teacher="language"),
}
TINY = dict(n_worlds=4, chunk=8, budget=400, learning_starts=64, replay_capacity=4096, eval_every=200,
            eval_layouts=4, heldout_states=16, target_every=5)
TIME_COLUMNS = ("wall_s",)


def _sha(x) -> str:
    import numpy as np
    a = np.ascontiguousarray(np.asarray(x))
    return hashlib.sha256(str(a.dtype).encode() + str(a.shape).encode() + a.tobytes()).hexdigest()


def fingerprint(name: str, fields: dict) -> dict:
    import jax

    import ceil_jax
    from ceil_jax.config import Config
    try:
        from ceil_jax.driver import Run
    except ImportError:  # before ceil_jax.driver existed
        from ceil_jax.training import Run

    config = Config(**(TINY | fields))
    run = Run(config, jax.random.PRNGKey(7)).run()
    leaves = {}
    for part in ("params", "target", "opt_state", "proto", "replay", "key", "updates"):
        for path, leaf in jax.tree_util.tree_leaves_with_path(getattr(run.learner, part)):
            leaves[part + jax.tree_util.keystr(path)] = _sha(leaf)
    rows = [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in run.rows]
    text = json.dumps(rows, sort_keys=True, default=float)
    return {"run": name, "package": ceil_jax.__file__, "leaves": leaves,
            "rows": hashlib.sha256(text.encode()).hexdigest(), "n_rows": len(rows),
            "requests": [int(x) for x in run.requests()]}


CLI = ["--algo", "ceil", "--seeds", "2", "--budget", "200", "--eval-every", "100", "--worlds", "4", "--chunk", "8",
       "--batch-size", "16", "--replay-capacity", "4096", "--eval-layouts", "4", "--quiet"]


def fingerprint_cli() -> dict:
    """experiments/run.py on a tiny 2-seed ceil run: its metrics.csv (wall-clock columns left out)
    and every evaluated policy snapshot."""
    import csv
    import os
    import tempfile

    import ceil_jax
    from ceil_jax import experiment as EX
    from ceil_jax import snapshots as SN

    out = os.path.join(tempfile.mkdtemp(prefix="fingerprint_"), "run")
    assert EX.main(CLI + ["--out", out]) == 0
    with open(os.path.join(out, "metrics.csv")) as f:
        rows = [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in csv.DictReader(f)]
    leaves = {}
    for e in SN.entries(out):
        arrays, _ = SN.read(os.path.join(out, SN.FOLDER, e["file"]))
        for k, v in sorted(arrays.items()):
            leaves[f"snapshot lane {e['lane']} at {e['requests']}: {k}"] = _sha(v)
    return {"run": "cli_ceil_2seeds", "package": ceil_jax.__file__, "leaves": leaves,
            "rows": hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest(), "n_rows": len(rows)}


def compare(a_path: str, b_path: str) -> int:
    def read(path):  # the JSON lines (the CLI run also prints its own "done: ..." line); .gz read as such
        import gzip
        with (gzip.open(path, "rt") if path.endswith(".gz") else open(path)) as f:
            return {r["run"]: r for r in (json.loads(x) for x in f if x.startswith("{"))}

    a, b = read(a_path), read(b_path)
    bad = 0
    for name in sorted(set(a) | set(b)):
        if name not in a or name not in b:
            print(f"{name}: only in {'the first' if name in a else 'the second'}")
            bad += 1
            continue
        la, lb = a[name]["leaves"], b[name]["leaves"]
        diff = sorted(k for k in set(la) | set(lb) if la.get(k) != lb.get(k))
        same_rows = a[name]["rows"] == b[name]["rows"]
        print(f"{name}: {len(la)} leaves, {len(diff)} differ; metric rows {'identical' if same_rows else 'DIFFER'}"
              + (f" ({', '.join(diff[:5])}{', ...' if len(diff) > 5 else ''})" if diff else ""))
        bad += bool(diff) + (not same_rows)
    return 1 if bad else 0


def _field(text: str) -> tuple:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"--field {text!r}: give NAME=VALUE")
    try:
        return name, json.loads(value)
    except ValueError:
        return name, value


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--compare", nargs=2, metavar=("BEFORE", "AFTER"), help="compare two outputs")
    ap.add_argument("--only", nargs="*", choices=sorted(RUNS) + ["cli"], help="run only these")
    ap.add_argument("--field", nargs="*", default=[], metavar="NAME=VALUE",
                    help="Config fields over every run's but the CLI's (VALUE read as JSON, else a string), "
                         "e.g. seeds=3 idle_lanes=compute")
    args = ap.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    extra = dict(_field(f) for f in args.field)
    for name in args.only or list(RUNS) + ["cli"]:
        print(json.dumps(fingerprint_cli() if name == "cli" else fingerprint(name, RUNS[name] | extra)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
