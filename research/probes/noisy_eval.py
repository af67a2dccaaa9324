"""Test-time evaluation with a little exploration: the SPEC 4 evaluation of a snapshot (the learner
alone executing the main task on the fixed unseen layouts) where each decision is, with
probability ``eps``, a uniform legal decision instead of the greedy one.

The paper's metric is the greedy one (eps 0), and every run folder's curve is greedy.  A greedy
policy that picks a decision which changes nothing (PICKUP on an empty cell, a craft already made)
repeats it until the cap, while training executions, with eps_exec 0.03, break such loops
(docs/results.md, 2026-12-18).  This probe measures how much of a greedy zero is that loop: the
same snapshot, the same layouts, at eps 0 (reproduces the recorded ``eval_success``) and at the
training's eps_exec.  ``[do]``'s gate is never opened by chance (eps_do 0); evaluation starts
inside the execution of the root, so the gate is not consulted anyway.

    python research/probes/noisy_eval.py runs/scratch_perf_ahil_s0 300032 600032 --eps 0 0.03
    python research/probes/noisy_eval.py policies/ceil_performance.npz --eps 0 0.03 0.1

One JSON line per (snapshot, eps), appended to --out.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))  # the repository root

from ceil_jax import Config  # noqa: E402
from ceil_jax import conversation as CV  # noqa: E402
from ceil_jax import evaluation as EV  # noqa: E402
from ceil_jax import network as N  # noqa: E402
from ceil_jax import protocol as P  # noqa: E402
from ceil_jax import snapshots as SN  # noqa: E402
from ceil_jax import world as W  # noqa: E402
from ceil_jax.learner import choose  # noqa: E402

HIERARCHICAL = ("ceil", "ahil", "hil")


def make(config: Config, n_layouts: int):
    """``evaluate(params, known, eps, repeat) -> evaluation.Evaluation`` on the first ``n_layouts``
    evaluation layouts of ``config``, compiled once (``eps`` is traced); repeat 0 uses the
    training evaluator's key, repeat r > 0 another key (only eps > 0 depends on it)."""
    proto = P.make(config)
    net = N.for_config(config)
    gated = proto.algo.gated
    values = config.values(eps_do=0.0)

    def policy(pe, key, conv, legal):
        params, eps = pe
        q, logit = net.apply({"params": params}, jax.vmap(W.planes)(conv.world.cells, conv.world.agent),
                             conv.world.inventory, CV.intention(conv))
        return choose(q, logit, legal, values, jnp.full(q.shape[0], eps), key, rule=config.do_rule, greedy=False)[:2]

    evaluator = EV.make_evaluator(proto, policy, n_layouts)
    layouts = EV.eval_keys(config.eval_seed, n_layouts)

    def evaluate(params, known, eps: float, repeat: int = 0) -> EV.Evaluation:
        key = jax.random.PRNGKey(config.eval_seed)
        if repeat:
            key = jax.random.fold_in(key, repeat)
        return evaluator((params, jnp.float32(eps)), jnp.asarray(known, bool), layouts, key)

    return evaluate


def params_of(arrays: dict, config: Config):
    """The Q-network parameters stored in a snapshot's or policy file's arrays."""
    tmpl = N.init_params(jax.random.PRNGKey(0), N.for_config(config))
    flat, treedef = jax.tree_util.tree_flatten_with_path(tmpl)
    return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(arrays["params/" + jax.tree_util.keystr(p)]) for p, _ in flat])


def policy_config(meta: dict) -> Config:
    """The configuration a policy file was trained with, as far as evaluation depends on it."""
    fields = ("preset", "algo", "teacher", "task", "success_head", "kernel_init") + SN.NETWORK_FIELDS
    return Config(**{k: meta[k] for k in fields if k in meta})


def _hierarchical(config: Config, path: str) -> Config:
    if config.algo not in HIERARCHICAL:
        raise ValueError(f"the probe is for the hierarchical learners ({', '.join(HIERARCHICAL)}), {path} is {config.algo}")
    return config


def targets(path: str, requests: list[int], lane: int):
    """(config, [(label dict, arrays)]) of a run folder's snapshots at ``requests`` or of one policy
    file; SnapshotError / ValueError name what is missing."""
    if os.path.isfile(path):
        if requests:
            raise ValueError(f"{path} is one policy file; request counts choose snapshots of a run folder")
        arrays, meta = SN.read(path)
        if meta is None:
            raise ValueError(f"{path} is a run's snapshot file without meta; pass its run folder and request count")
        label = {"run": os.path.basename(path), "lane": meta["lane"], "requests": meta["requests"],
                 "eval_success": meta["eval_success"], "source": meta["source"]}
        return _hierarchical(policy_config(meta), path), [(label, arrays)]
    try:
        with open(os.path.join(path, "config.json")) as f:
            config = Config(**json.load(f)["config"])
    except (OSError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a policy file or a run folder with a config.json ({e})") from None
    _hierarchical(config, path)
    if not requests:
        raise ValueError(f"{path} is a run folder: name the request counts of its snapshots")
    es = {(e["lane"], e["requests"]): e for e in SN.entries(path)}
    missing = [r for r in requests if (lane, r) not in es]
    if missing:
        have = sorted(r for (ln, r) in es if ln == lane)
        raise ValueError(f"{path} lane {lane} has no snapshot at {missing}; it has {have}")
    out = []
    for r in requests:
        e = es[(lane, r)]
        arrays, _ = SN.read(os.path.join(path, SN.FOLDER, e["file"]))
        out.append(({"run": os.path.basename(os.path.normpath(path)), "lane": lane, "requests": r,
                     "eval_success": e["eval_success"]}, arrays))
    return config, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Evaluate snapshots on the unseen layouts greedily and with exploration eps.")
    ap.add_argument("path", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--eps", type=float, nargs="+", default=[0.0, 0.03], help="exploration rates (default 0 0.03)")
    ap.add_argument("--repeats", type=int, default=3, help="evaluations with different keys per eps > 0 (default 3)")
    ap.add_argument("--layouts", type=int, default=None, help="the first N evaluation layouts (default the run's eval_layouts)")
    ap.add_argument("--out", default="research/results/probes/noisy_eval.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    bad = [e for e in args.eps if not 0 <= e <= 1]
    if bad or args.repeats < 1 or (args.layouts is not None and args.layouts < 1):
        print(f"error: --eps must lie in [0, 1] (got {bad}), --repeats >= 1, --layouts >= 1", file=sys.stderr)
        return 2
    try:
        config, snaps = targets(args.path, args.requests, args.lane)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    n = args.layouts or config.eval_layouts
    evaluate = make(config, n)
    for label, arrays in snaps:
        params, known = params_of(arrays, config), arrays["known"]
        for eps in args.eps:
            evs = [evaluate(params, known, eps, r) for r in range(args.repeats if eps > 0 else 1)]
            rates = [ev.rate for ev in evs]
            line = {**label, "probe": "noisy_eval", "layouts": n, "eps": eps, "success_mean": round(float(np.mean(rates)), 4),
                    "success_per_repeat": rates, "mean_steps": round(float(np.mean([ev.steps.mean() for ev in evs])), 1)}
            print(json.dumps(line), flush=True)
            with open(args.out, "a") as f:
                f.write(json.dumps(line) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
