"""What an idle lane costs (``Config.idle_lanes``): the main command's shape (the default preset,
ceil, 4 lanes, 32 worlds), its replay filled by a few acting chunks, then the update call and the
acting chunk timed with 4, 2 and 1 of the 4 lanes active, under 'compute' (an idle lane computed
and its result dropped, every run before session 37) and 'skip' (left out by lax.cond), the two
trainers in one process, measured one after the other in alternating rounds.

A lane is idle in an update call when another lane has more updates due in its chunk (one per 16
requests: a lane that talks makes more requests per micro-step than one that executes) and in
both programs once its budget is spent (the lanes of a run end at different times).

One JSON line per (program, mode, active lanes): the best of ``--rounds`` windows of ``--calls``
calls, seconds per call, and the ratio to 'compute' with all 4 lanes active; compile time apart.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lanes", type=int, default=4)
    ap.add_argument("--calls", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)
    if args.lanes < 2:
        raise SystemExit(f"--lanes {args.lanes}: at least 2 (a lane is idle only beside an active one)")
    if args.calls < 1 or args.rounds < 1:
        raise SystemExit("--calls and --rounds: at least 1")

    import jax
    import jax.numpy as jnp

    from ceil_jax import Config
    from ceil_jax import driver as DR

    lanes = args.lanes
    actives = sorted({lanes, max(1, lanes // 2), 1}, reverse=True)
    runs, compile_s = {}, {}
    for mode in ("compute", "skip"):
        cfg = Config(algo="ceil", seeds=lanes, n_worlds=32, budget=10 ** 9, idle_lanes=mode)
        run = DR.Run(cfg, jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        for _ in range(4):
            run._act()
        run.learner, _ = run.trainer.update(run.learner, run.values, jnp.ones(lanes, bool))
        jax.block_until_ready(run.learner.params)
        compile_s[mode] = time.perf_counter() - t0
        runs[mode] = run

    def act(run, active):
        run.learner, out = run.trainer.act(run.learner, run.values, run.frl_eps()[:, None], jnp.asarray(run.beta()),
                                           active, jnp.full(lanes, run.config.budget, jnp.int32))
        return out

    def update(run, active):
        run.learner, out = run.trainer.update(run.learner, run.values, active)
        return out

    programs = {"update": update, "act": act}
    best = {}
    for _ in range(args.rounds):
        for name, program in programs.items():
            for n in actives:
                active = jnp.arange(lanes) < n
                for mode, run in runs.items():
                    jax.block_until_ready(program(run, active))  # the first call with this mask
                    t0 = time.perf_counter()
                    for _ in range(args.calls):
                        out = program(run, active)
                    jax.block_until_ready((out, run.learner.params))
                    s = (time.perf_counter() - t0) / args.calls
                    best[name, mode, n] = min(best.get((name, mode, n), float("inf")), s)
    for name in programs:
        for n in actives:
            for mode in runs:
                s = best[name, mode, n]
                print(json.dumps({"benchmark": "idle_lanes", "label": args.label, "program": name, "idle_lanes": mode,
                                  "lanes": lanes, "active_lanes": n, "s_per_call": s,
                                  "x_compute_all_active": s / best[name, "compute", lanes],
                                  "compile_s": compile_s[mode], "calls": args.calls, "rounds": args.rounds,
                                  "jax": jax.__version__, "machine": platform.machine(), "cpus": os.cpu_count()}),
                      flush=True)


if __name__ == "__main__":
    sys.path.insert(0, HERE)
    main()
