"""What a run's transition ring holds, by age: reads the replay of a run folder's saved checkpoints
(``checkpoints/state/<requests>``, raw, without building the trainer) and counts, per window of
``--window`` transitions in the order they were written (one transition per request), the
primitive decisions, the ones the teacher labelled, how many of those were wrong, the teacher's
PICKUP labels and the corrected decisions; and in all, what the ring still holds.  The windows are in
order of writing only while the ring has not wrapped (``in_write_order``: position == records
held); after a wrap only the totals are meaningful.  One JSON line per checkpoint and lane, appended to --out:

    python research/probes/transition_labels.py runs/replay_t1m_perf_ceil_s0 660000
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import tasks as T
from ceil_jax.decisions import DECISION_NAMES, DO, DONE, PRIM0


PICKUP = PRIM0 + list(DECISION_NAMES[PRIM0:DO]).index("PICKUP")


def windows(dec: np.ndarray, has: np.ndarray, lab: np.ndarray, corr: np.ndarray, window: int,
            intention: np.ndarray | None = None, task: int | None = None) -> list[dict]:
    """Per ``window`` records of one lane's transition ring (arrays [n] in slot order); with
    ``intention`` [n] and a ``task`` id, also the records taken with that task on top, the
    teacher's labels on them and how many of those labels are [done]."""
    out = []
    for a in range(0, dec.shape[0], window):
        sl = slice(a, a + window)
        d, h = dec[sl], has[sl]
        prim = (d >= PRIM0) & (d < DO)
        w = {"from": a, "to": a + d.shape[0], "primitive_share": float(prim.mean()),
             "labelled_primitives": int((prim & h).sum()),
             "labelled_primitives_wrong": int(((lab[sl] != d) & prim & h).sum()),
             "pickup_labels": int(((lab[sl] == PICKUP) & h).sum()), "done_labels": int(((lab[sl] == DONE) & h).sum()),
             "corrected_share": float(corr[sl].mean())}
        if task is not None:
            on = intention[sl] == task
            w |= {"task_records": int(on.sum()), "task_labels": int((on & h).sum()),
                  "task_done_labels": int((on & h & (lab[sl] == DONE)).sum())}
        out.append(w)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("steps", nargs="+", type=int, help="checkpoint steps (requests) under RUN/checkpoints/state")
    ap.add_argument("--window", type=int, default=60_000)
    ap.add_argument("--intention", default=None, help="also count, per window, the records and labels with this task on top (e.g. get_wood)")
    ap.add_argument("--out", default="research/results/probes/transition_labels.jsonl")
    args = ap.parse_args(argv)
    task = None
    if args.intention is not None:
        if args.intention not in T.NAMES:
            sys.exit(f"error: --intention must be a task name, one of {', '.join(T.NAMES)}")
        task = T.index(args.intention)
    import orbax.checkpoint as ocp
    warnings.filterwarnings("ignore")
    root = os.path.join(args.run, "checkpoints", "state")
    for step in args.steps:
        path = os.path.abspath(os.path.join(root, str(step), "state"))
        if not os.path.isdir(path):
            sys.exit(f"error: no checkpoint step {step} under {root!r} (there: {sorted(os.listdir(root)) if os.path.isdir(root) else 'nothing'})")
        replay = ocp.PyTreeCheckpointer().restore(path)["replay"]
        rec, pos, size = replay["records"], np.asarray(replay["pos"]), np.asarray(replay["size"])
        for lane in range(pos.shape[0]):
            n = int(size[lane, 0])
            dec, has, lab, corr = (np.asarray(rec[k])[lane, :n] for k in ("decision", "has_label", "label", "corrected"))
            kind = np.asarray(rec["kind"])[lane, :n]
            assert (kind == 1).all(), "the first segment holds transitions only"
            prim = (dec >= PRIM0) & (dec < DO)
            # slots in the order written while the ring has not wrapped (position == records held)
            line = {"run": args.run, "requests": step, "lane": lane, "transitions_held": n,
                    "ring_position": int(pos[lane, 0]), "in_write_order": int(pos[lane, 0]) == n,
                    "labelled_primitives": int((prim & has).sum()), "pickup_labels": int(((lab == PICKUP) & has).sum()),
                    "windows": windows(dec, has, lab, corr, args.window, np.asarray(rec["intention"])[lane, :n], task)}
            if task is not None:
                line["intention"] = args.intention
            D.emit(line, args.out, echo={k: v for k, v in line.items() if k != "windows"})
    return 0


if __name__ == "__main__":
    sys.exit(main())
