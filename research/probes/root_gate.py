"""Does the learner open the ``[do]`` gate on the main task where an episode starts?  For a gated
learner (ceil, ahil) a training episode begins talking, with the main task alone on the stack:
``[do]`` is taken there only where the success head's estimate sigmoid(logit) >= tau (SPEC 6).
Taking it is the one level-IV utterance of a whole episode (utterance levels: tree distance,
SPEC 7b), so the share of starts where the gate opens bounds how much of ceil's talk can be
level IV.  This probe evaluates a snapshot on the fixed unseen layouts' start states: the
estimate there, the share at or above tau, the learner's greedy talking decision where the
gate stays shut, and beside it the greedy test-time success from the same layouts (which
starts inside the execution of the root, SPEC 4), per layout, so the estimate can be set
against the outcome it estimates (calibration).  One JSON line per snapshot, appended to --out:

    python research/probes/root_gate.py runs/levels_perf_ceil_s0_t2m 1170065
    python research/probes/root_gate.py policies/ceil_performance.npz --tau 0.9

The default tau is the run's (its config.json's values; for a policy file, its configuration's
preset value, ``snapshots.probe_targets``).  With ``jcom='head'`` it also reports J_com's own
values there: Q_com([do]) against Q_com of the talking decision Q picks, and the share of start
states where [do] would win the argmax (SPEC 7c: what decides [do] where the mask is open).
"""
from __future__ import annotations

import argparse
import sys
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import conversation as CV
from ceil_jax import diagnostics as D
from ceil_jax import evaluation as EV
from ceil_jax import network as N
from ceil_jax import protocol as P
from ceil_jax import snapshots as SN
from ceil_jax import world as W


def summarise(p: np.ndarray, success: np.ndarray, tau: float, shut_decisions: list[str]) -> dict:
    """The gate at the start states: estimates ``p`` [n] (sigmoid of the success logit), the
    greedy test-time ``success`` [n] bool of the same layouts, the threshold ``tau``, and the
    names of the greedy non-[do] decisions where p < tau (in layout order)."""
    p, success = np.asarray(p, float), np.asarray(success, bool)
    gate = p >= tau
    rate = lambda m: round(float(success[m].mean()), 4) if m.any() else None  # noqa: E731
    return {"layouts": int(p.size), "tau": tau, "gate_open_share": round(float(gate.mean()), 4),
            "estimate_mean": round(float(p.mean()), 4),
            "estimate_quantiles_10_50_90": [round(float(q), 4) for q in np.quantile(p, [0.1, 0.5, 0.9])],
            "success": round(float(success.mean()), 4), "success_where_open": rate(gate), "success_where_shut": rate(~gate),
            "shut_decisions": dict(Counter(shut_decisions).most_common())}


def q_com_summary(q_com_do, q_com_talk) -> dict:
    """With ``jcom='head'``: J_com's own values at the start states, Q_com([do]) [n] against
    Q_com of the talking decision Q picks [n] (which [do] must beat where the mask is open)."""
    do, talk = np.asarray(q_com_do, float), np.asarray(q_com_talk, float)
    return {"q_com_do_mean": round(float(do.mean()), 4), "q_com_talk_mean": round(float(talk.mean()), 4),
            "q_com_do_wins_share": round(float((do > talk).mean()), 4)}


def start_states(config, params, known, n: int):
    """(estimate [n], greedy non-[do] decision [n], and with ``jcom='head'`` (Q_com([do]) [n],
    Q_com of that decision [n]), else None) at the first ``n`` evaluation layouts' start states: a
    fresh conversation, talking, the main task alone on the stack."""
    proto, net = P.make(config), N.for_config(config)
    conv = jax.vmap(proto.new_conversation)(W.resets(EV.eval_keys(config.eval_seed, n), config.task_id, config.layout_params))
    legal = jax.vmap(proto.legal_one, in_axes=(0, None))(conv, jnp.asarray(known, bool))
    q, logit = net.apply({"params": params}, jax.vmap(W.planes)(conv.world.cells, conv.world.agent),
                         conv.world.inventory, CV.intention(conv))
    q, q_com = N.split_q(q)
    u = jnp.argmax(jnp.where(legal & (jnp.arange(P.N_DECISIONS) != P.DO), q, -jnp.inf), axis=1)
    com = None if q_com is None else (np.asarray(q_com[:, P.DO]), np.asarray(jnp.take_along_axis(q_com, u[:, None], 1)[:, 0]))
    return np.asarray(jax.nn.sigmoid(logit)), np.asarray(u), com


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="The [do] gate on the main task at the unseen layouts' start states, against their greedy success.")
    ap.add_argument("path", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--tau", type=float, default=None, help="the gate's threshold (default: the run's tau; for a policy file its preset's)")
    ap.add_argument("--layouts", type=int, default=None, help="the first N evaluation layouts (default the run's eval_layouts)")
    ap.add_argument("--out", default="research/results/probes/root_gate.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    if (args.tau is not None and not 0 <= args.tau <= 1) or (args.layouts is not None and args.layouts < 1):
        print("error: --tau must lie in [0, 1], --layouts >= 1", file=sys.stderr)
        return 2
    try:
        config, values, snaps = SN.probe_targets(args.path, args.requests, args.lane)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not P.make(config).algo.gated:
        print(f"error: {args.path} is {config.algo}, which has no [do] gate (the gated learners: ceil, ahil)", file=sys.stderr)
        return 2
    tau = values.as_dict()["tau"] if args.tau is None else args.tau  # as written
    n = args.layouts or config.eval_layouts
    evaluate = D.noisy_evaluator(config, values, n)
    for label, path in snaps:
        params, known = SN.policy_params(path, config)
        p, u, com = start_states(config, params, known, n)
        ev = evaluate(params, known, 0.0)
        shut = [P.DECISION_NAMES[int(d)] for d, pi in zip(u, p) if pi < tau]
        extra = {} if com is None else q_com_summary(*com)
        D.emit({**label, "probe": "root_gate", **summarise(p, ev.success, round(tau, 4), shut), **extra}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
