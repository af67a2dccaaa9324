"""When does a gated learner execute the main task, and how do those executions end?  Reads the
replay of a run folder's saved checkpoints (``checkpoints/state/<requests>``, raw, as
``transition_labels.py``) and counts the ``[do]`` transitions on the main task (the level-IV
utterances, SPEC 7b) per window of ``--window`` transitions in the order written, split by what the
inventory held when ``[do]`` was taken: nothing (the episode's start: nothing collected yet) or
something (the subtasks partly done); and, from the outcome ring (the newest executions), the
main task's executions by the same split with their mean score.  One JSON line per checkpoint
and lane, appended to --out:

    python research/probes/main_task_executions.py runs/levels_perf_ceil_s0_t2m 2000000
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T
from ceil_jax.decisions import DO


def by_start(decision: np.ndarray, intention: np.ndarray, inventory: np.ndarray, main: int) -> tuple[np.ndarray, np.ndarray]:
    """(from the start [n] bool, after progress [n] bool): the records that are ``[do]`` on task
    ``main``, taken with an empty inventory [n, items] or with something in it."""
    do_main = (decision == DO) & (intention == main)
    empty = ~inventory.astype(bool).any(axis=1)
    return do_main & empty, do_main & ~empty


def windows(decision, intention, inventory, main: int, window: int) -> list[dict]:
    """Per ``window`` records of ``decision``, ``intention`` [n] and ``inventory`` [n, items] (slot
    order): the ``[do]``s on task ``main`` from the start and after progress (``by_start``)."""
    out = []
    for a in range(0, decision.shape[0], window):
        sl = slice(a, a + window)
        s, p = by_start(decision[sl], intention[sl], inventory[sl], main)
        out.append({"from": a, "to": a + decision[sl].shape[0], "do_main_from_start": int(s.sum()), "do_main_after_progress": int(p.sum())})
    return out


def outcomes(intention, inventory, score, main: int) -> dict:
    """The main task's executions in the outcome ring, by start, with their mean score."""
    s, p = by_start(np.full(intention.shape, DO), intention, inventory, main)
    mean = lambda m: round(float(score[m].mean()), 4) if m.any() else None  # noqa: E731
    return {"outcomes_held": int(intention.shape[0]), "main_from_start": int(s.sum()), "main_from_start_score": mean(s),
            "main_after_progress": int(p.sum()), "main_after_progress_score": mean(p)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("steps", nargs="+", type=int, help="checkpoint steps (requests) under RUN/checkpoints/state")
    ap.add_argument("--window", type=int, default=150_000)
    ap.add_argument("--out", default="research/results/probes/main_task_executions.jsonl")
    args = ap.parse_args(argv)
    try:
        config, _ = SN.run_config(args.run)
    except SN.SnapshotError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if config.algo not in ("ceil", "ahil"):
        print(f"error: {args.run} is {config.algo}; only the gated learners (ceil, ahil) execute", file=sys.stderr)
        return 2
    import orbax.checkpoint as ocp
    warnings.filterwarnings("ignore")
    seg_t, seg_x, _ = config.replay_segments
    main_task = T.index(config.task)
    root = os.path.join(args.run, "checkpoints", "state")
    for step in args.steps:
        path = os.path.abspath(os.path.join(root, str(step), "state"))
        if not os.path.isdir(path):
            print(f"error: no checkpoint step {step} under {root!r} (there: {sorted(os.listdir(root)) if os.path.isdir(root) else 'nothing'})",
                  file=sys.stderr)
            return 2
        replay = ocp.PyTreeCheckpointer().restore(path)["replay"]
        rec, pos, size = replay["records"], np.asarray(replay["pos"]), np.asarray(replay["size"])
        for lane in range(pos.shape[0]):
            n, m = int(size[lane, 0]), int(size[lane, 2])
            get = lambda k, a, b: np.asarray(rec[k])[lane, a:b]  # noqa: E731
            o0 = seg_t + seg_x
            assert (get("kind", 0, n) == 1).all() and (get("kind", o0, o0 + m) == 3).all(), "segments as the config says"
            line = {"run": os.path.basename(os.path.normpath(args.run)), "probe": "main_task_executions", "requests": step,
                    "lane": lane, "transitions_held": n, "in_write_order": int(pos[lane, 0]) == n,
                    **outcomes(get("intention", o0, o0 + m), get("inventory", o0, o0 + m), get("score", o0, o0 + m), main_task),
                    "windows": windows(get("decision", 0, n), get("intention", 0, n), get("inventory", 0, n), main_task, args.window)}
            D.emit(line, args.out, echo={k: v for k, v in line.items() if k != "windows"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
