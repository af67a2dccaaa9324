"""Which hidden units are silent under which intention?  At the start states of the first
--layouts unseen evaluation layouts (nothing held), with each --intentions entry on top of the
stack (and ``mixed``: the listed intentions in turn over the layouts), counts for every hidden
ReLU layer of a run folder's evaluated snapshot (or a policy file's) the units that are
positive on at least one input (``alive``, the last convolution's count is
``network.encoder_alive``'s) and those ReDo would recycle on that batch (score at most
--threshold, ``recycle.dormant``).  One JSON line per snapshot and intention, appended to --out:

    python research/probes/dormant_by_intention.py runs/perf_hil_c64 600000 --lane 0
"""
from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from ceil_jax import diagnostics as D
from ceil_jax import evaluation as EV
from ceil_jax import network as N
from ceil_jax import recycle as RC
from ceil_jax import snapshots as SN
from ceil_jax import tasks as T
from ceil_jax import world as W

DEFAULT_INTENTIONS = ("get_wood", "get_stone", "make_stone_pickaxe", "bake_pork")


def count(params, net, config, intentions, n: int, threshold: float) -> dict:
    """{name: {"alive": {layer: units}, "redo": {layer: units}}} for each intention name in
    ``intentions`` and for "mixed" (them in turn), at the start states of ``n`` evaluation layouts."""
    keys = EV.eval_keys(config.eval_seed, n)
    worlds = jax.vmap(W.reset, in_axes=(0, None, None))(keys, config.task_id, config.layout_params)
    grid = jax.vmap(W.planes)(worlds.cells, worlds.agent)
    ids = np.array([T.index(i) for i in intentions], np.int32)
    out = {}
    for name, top in [(i, np.full(n, T.index(i), np.int32)) for i in intentions] + [("mixed", ids[np.arange(n) % len(ids)])]:
        acts = RC.activations(net, params, grid, worlds.inventory, jnp.asarray(top))
        out[name] = {"alive": {k: int(jnp.sum(jnp.any(a.reshape(-1, a.shape[-1]) > 0, axis=0))) for k, a in acts.items()},
                     "redo": {k: int(v.sum()) for k, v in RC.dormant(acts, threshold).items()}}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a run folder of experiments/run.py (config.json, checkpoints/evals) or a policy file (.npz)")
    ap.add_argument("requests", nargs="*", type=int, help="a run folder's snapshots (request counts in checkpoints/evals/index.jsonl)")
    ap.add_argument("--intentions", default=",".join(DEFAULT_INTENTIONS), help="comma-separated task names")
    ap.add_argument("--lane", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--threshold", type=float, default=0.1, help="ReDo's score threshold (Config.redo_threshold)")
    ap.add_argument("--out", default="research/results/probes/dormant_by_intention.jsonl", help="JSONL file appended to")
    args = ap.parse_args(argv)
    intentions = [i for i in args.intentions.split(",") if i]
    bad = [i for i in intentions if i not in T.NAMES]
    if bad or not intentions:
        print(f"error: --intentions {args.intentions!r}: {bad or 'none given'} not tasks; each one of {', '.join(T.NAMES)}",
              file=sys.stderr)
        return 2
    try:
        config, _, snaps = SN.probe_targets(args.run, args.requests, args.lane)
    except (ValueError, OSError) as e:  # SnapshotError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    net = N.for_config(config)
    for label, path in snaps:
        params, _ = SN.policy_params(path, config)
        for name, c in count(params, net, config, intentions, args.layouts, args.threshold).items():
            D.emit({**label, "probe": "dormant_by_intention", "intention": name, "layouts": args.layouts,
                    "threshold": args.threshold, **c}, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
