"""How much of a run's replay is a no-op PICKUP loop: reads the replay of a run folder's saved
checkpoints (``checkpoints/state/<requests>``, raw, without building the trainer) and counts,
among the EXEC records (a ceil / ahil execution's own decisions, imitated with its score as the
weight) of one intention, the PICKUPs taken where nothing can be picked up (the cell under the
agent is empty: the decision changes nothing), with the score their executions got.  One JSON
line per checkpoint and lane, appended to --out:

    python research/probes/replay_loops.py runs/scratch_perf_ceil_s0 570059 600000 --intention get_wood

Beside the PICKUPs it counts every primitive the world maps to the same state (a move into block
or water; an interaction that does nothing there: nothing to pick up, no such recipe, or needs
unmet), per action (``noop_by_action``).

With ``--lengths`` it reports instead how long the executions of the intention were (decisions
per execution, at any depth inside it) and their mean score by length: a training execution
success that counts executions begun one decision before the end is not the test-time success
of executing the task from a fresh layout (``research/results/probes/exec_lengths.jsonl``):

    python research/probes/replay_loops.py runs/scratch_perf_ahil_s0 600000 --intention bake_pork --lengths
"""
from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import protocol as P
from ceil_jax import replay as RB
from ceil_jax import rules as R
from ceil_jax import tasks as T


def count(records: dict, outcome_id: np.ndarray, outcome_score: np.ndarray, intention: int) -> dict:
    """The counts of one lane's replay (numpy arrays of ``replay.Records`` fields, [capacity, ...];
    the outcome ring's ids and scores): the no-op PICKUPs, and (``noop_by_action``) every
    primitive of the intention's EXEC records that ``world.step`` maps to the same cells, agent
    and inventory, per action as [no-ops, taken]."""
    kind, inten, dec = records["kind"], records["intention"], records["decision"]
    eid, agent, cells = records["exec_id"], records["agent"].astype(np.int64), records["cells"]
    score_of = dict(zip(outcome_id[outcome_id >= 0].tolist(), outcome_score[outcome_id >= 0].tolist()))
    mine = (kind == RB.EXEC) & (inten == intention)
    under = cells[np.arange(len(cells)), agent[:, 0], agent[:, 1]]
    noop = mine & (dec == P.PRIM0 + R.PICKUP) & (under == R.EMPTY)
    ids = eid[mine]
    newest = ids >= np.quantile(ids, 0.9) if ids.size else ids.astype(bool)
    loop_execs = np.unique(eid[noop])
    scores = np.array([score_of.get(int(e), np.nan) for e in eid[noop]])
    return {"exec_records": int((kind == RB.EXEC).sum()), "records_of_intention": int(mine.sum()),
            "noop_pickups": int(noop.sum()),
            "noop_share": round(float(noop[mine].mean()), 4) if mine.any() else None,
            "noop_share_newest_tenth_of_executions": round(float(noop[mine][newest].mean()), 4) if mine.any() else None,
            "executions": int(np.unique(ids).size), "executions_with_noop": int(loop_execs.size),
            "noop_score_mean": round(float(np.nanmean(scores)), 4) if np.isfinite(scores).any() else None,
            "noop_pickups_in_satisfied_executions": int(np.nansum(scores > 0)),
            **any_noops(records, mine, score_of)}


def unchanged(cells: np.ndarray, agent: np.ndarray, inventory: np.ndarray, action: np.ndarray) -> np.ndarray:
    """bool [n]: primitive ``action`` (0..8) leaves cells [n, 10, 10], agent [n, 2] and inventory
    [n, 19] as they were under ``world.step``."""
    import jax
    import jax.numpy as jnp
    from ceil_jax import world as W

    def one(c, a, i, act):
        s = W.WorldState(c, a.astype(jnp.int32), i, jnp.int32(0), jnp.int32(0))
        t = W.step(s, act)
        return jnp.all(t.cells == s.cells) & jnp.all(t.agent == s.agent) & jnp.all(t.inventory == s.inventory)
    if len(action) == 0:
        return np.zeros(0, bool)
    return np.asarray(jax.jit(jax.vmap(one))(cells, agent, inventory, action.astype(np.int32)))


def any_noops(records: dict, mine: np.ndarray, score_of: dict) -> dict:
    """Among ``mine`` (EXEC records of one intention), the primitive decisions that change nothing."""
    prim = mine & (records["decision"] >= P.PRIM0) & (records["decision"] < P.DO)
    act = records["decision"][prim] - P.PRIM0
    same = unchanged(records["cells"][prim], records["agent"][prim], records["inventory"][prim], act)
    scores = np.array([score_of.get(int(e), np.nan) for e in records["exec_id"][prim][same]])
    return {"noop_any": int(same.sum()), "noop_any_share": round(float(same.sum() / mine.sum()), 4) if mine.any() else None,
            "noop_any_in_satisfied_executions": int(np.nansum(scores > 0)),
            "noop_by_action": {R.ACTIONS[a]: [int((same & (act == a)).sum()), int((act == a).sum())]
                               for a in range(R.N_ACTIONS) if (act == a).any()}}


BUCKETS = ((1, 2), (3, 10), (11, 50), (51, None))  # decisions per execution


def lengths(records: dict, intention: int) -> dict:
    """The executions of ``intention`` (its OUTCOME records) whose decisions are all still in the
    EXEC ring (ids after the oldest one kept there): how many there are, the median of their
    decisions (EXEC records with their exec_id, any intention on top), and per length bucket the
    count and mean score."""
    kind, eid, inten = records["kind"], records["exec_id"], records["intention"]
    ex = kind == RB.EXEC
    ids_kept, n_kept = np.unique(eid[ex], return_counts=True)
    n_of = dict(zip(ids_kept.tolist(), n_kept.tolist()))
    lo = int(ids_kept.min()) if ids_kept.size else np.iinfo(np.int32).max
    sel = (kind == RB.OUTCOME) & (inten == intention) & (eid > lo)
    ids, score = eid[sel], records["score"][sel].astype(np.float64)
    n = np.array([n_of.get(int(i), 0) for i in ids], np.int64)
    out = {"executions": int(ids.size), "decisions_median": float(np.median(n)) if n.size else None,
           "score_mean": round(float(score.mean()), 4) if n.size else None}
    for a, b in BUCKETS:
        m = (n >= a) & ((n <= b) if b else True)
        name = f"decisions_{a}-{b}" if b else f"decisions_{a}+"
        out[name] = [int(m.sum()), round(float(score[m].mean()), 4) if m.any() else None]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="No-op PICKUP loops in the replay of a run folder's checkpoints.")
    ap.add_argument("run", help="a run folder of experiments/run.py (checkpoints/state)")
    ap.add_argument("requests", type=int, nargs="+", help="checkpoint steps (the folder names under checkpoints/state)")
    ap.add_argument("--intention", default="get_wood", help=f"one of {', '.join(T.NAMES)}")
    ap.add_argument("--lengths", action="store_true", help="the intention's executions by length and score instead")
    ap.add_argument("--out", default=None, help="JSONL file appended to (default research/results/probes/"
                    "replay_loops.jsonl, with --lengths exec_lengths.jsonl)")
    args = ap.parse_args(argv)
    args.out = args.out or f"research/results/probes/{'exec_lengths' if args.lengths else 'replay_loops'}.jsonl"
    if args.intention not in T.NAMES:
        ap.error(f"--intention must be one of {', '.join(T.NAMES)}, got {args.intention!r}")
    root = os.path.join(args.run, "checkpoints", "state")
    have = sorted(int(d) for d in os.listdir(root) if d.isdigit()) if os.path.isdir(root) else []
    missing = [r for r in args.requests if r not in have]
    if missing:
        print(f"error: {args.run} has no checkpoint at {missing}; it has {have}", file=sys.stderr)
        return 2
    import orbax.checkpoint as ocp
    for r in args.requests:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            replay = ocp.PyTreeCheckpointer().restore(os.path.abspath(os.path.join(root, str(r), "state")))["replay"]
        recs = {k: np.asarray(v) for k, v in replay["records"].items()}
        for lane in range(recs["kind"].shape[0]):
            mine = {k: v[lane] for k, v in recs.items()}
            found = lengths(mine, T.index(args.intention)) if args.lengths else count(
                mine, np.asarray(replay["outcome_id"])[lane], np.asarray(replay["outcome_score"])[lane], T.index(args.intention))
            line = {"run": os.path.basename(os.path.normpath(args.run)),
                    "probe": "exec_lengths" if args.lengths else "replay_loops", "requests": r,
                    "lane": lane, "intention": args.intention, **found}
            D.emit(line, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
