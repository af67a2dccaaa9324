"""Learning throughput of the main command's shape (issue 21): requests/s of a real training run,
with the wall time split between acting, updates, target copies, evaluation, the held-out
measurement and the host, FLOPs per request from XLA's cost analysis, and the achieved GFLOP/s
beside a large float32 matmul timed in the same process (this machine's practical peak).

One JSON line per configuration (``--lanes 4,1,2``).  Each configuration is a ``driver.Run``
of the default preset (ceil unless ``--algo``) with the CLI's trainer shape (32 worlds, chunk 32),
trained for ``--requests`` requests per lane with an evaluation at request 0 and at the end
(``--eval-every``), exactly as ``experiments/run.py`` would.  The first call of every compiled
piece is timed apart as compile time; the split covers the rest.  ``requests_per_s`` is the
run's own rate (the training loop, evaluations included); ``main_command_requests_per_s``
re-weights the measured evaluation cost to the main command's schedule (one evaluation per
15,000 requests per lane, plus the one at request 0, over a 600K budget).

Runs against older commits too (only ``Run``, ``Trainer`` and ``Config`` are used; options the
commit lacks are left out), so that a speed-up is measured side by side: check the old commit out
in a worktree and run this file from there with ``PYTHONPATH`` pointing at it.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time


def _early_device_setup(argv):
    """``--host-devices N`` must reach JAX before its CPU backend starts."""
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--host-devices", type=int, default=None)
    known, _ = ap.parse_known_args(argv)
    if known.host_devices:
        import jax
        jax.config.update("jax_num_cpu_devices", known.host_devices)


def matmul_gflops(n=2048, repeats=5):
    import jax
    import jax.numpy as jnp
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    f(a).block_until_ready()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(a).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return 2 * n ** 3 / best / 1e9


def model_flops_per_sample(config) -> float:
    """The network's forward FLOPs per sample, counted by hand from its layer shapes (2 x the
    multiply-adds of every convolution and dense layer; normalisation and activations left out):
    the same count whatever formulation computes it (XLA's cost analysis counts a convolution
    differently from the matrix product that computes the same thing)."""
    from ceil_jax import tasks as T
    from ceil_jax.decisions import N_DECISIONS
    cin = 16 + (T.N_TASKS if config.intention_input == "early" else 0)
    first, stride, *middle, last = getattr(config, "encoder", None) or (16, 32, 64, 96, 128, 64)  # the paper's before it
    widths = [stride] + list(middle)
    layers = [(100, cin, first), (16, 9 * first, stride)] + [(16, 9 * a, b) for a, b in zip(widths, widths[1:])] + [
        (16, widths[-1], last), (1, 16 * last, 256), (1, 256 + 19 + T.N_TASKS, 256), (1, 256, N_DECISIONS), (1, 256, 1)]
    return float(sum(2 * m * k * n for m, k, n in layers))


def _flops(compiled):
    ca = compiled.cost_analysis()
    if isinstance(ca, (list, tuple)):
        ca = ca[0]
    return float(ca.get("flops", float("nan")))


class Timed:
    """A callable's first call (compile + run) and later calls, each waited for; a callable that
    dispatches to several compiled programs (``fn.variant(*args)`` names the one a call runs, as
    ``act`` under ``idle_lanes='skip'``) has the first call of each counted as compile."""

    def __init__(self, fn, name, times):
        self.fn, self.name, self.times = fn, name, times
        self.seen = set()

    def __call__(self, *a, **kw):
        import jax
        variant = self.fn.variant(*a, **kw) if hasattr(self.fn, "variant") else None
        t0 = time.perf_counter()
        out = jax.block_until_ready(self.fn(*a, **kw))
        dt = time.perf_counter() - t0
        key = "run" if variant in self.seen else "compile"
        self.times[self.name][key] += dt
        self.seen.add(variant)
        return out


def measure(args, lanes: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ceil_jax import Config
    try:
        from ceil_jax.config import FIELDS
    except ImportError:  # a commit before the configuration had concerns: its fields are Config's own
        import dataclasses
        FIELDS = tuple(f.name for f in dataclasses.fields(Config))
    from ceil_jax import network as N
    from ceil_jax import training as TR
    from ceil_jax import driver as DR

    fields = set(FIELDS)
    kw = dict(algo=args.algo, seeds=lanes, n_worlds=args.worlds, chunk=args.chunk, budget=args.requests,
              eval_every=args.eval_every, eval_layouts=args.eval_layouts)
    for name, value in (("devices", args.devices), ("replay_ratio", args.replay_ratio),
                        ("batch_size", args.batch_size), ("kernels", args.kernels), ("eval_batched", args.eval_batched),
                        ("encoder", args.encoder), ("idle_lanes", args.idle_lanes)):
        if value is not None:
            if name not in fields:
                raise SystemExit(f"this commit's Config has no field {name!r}")
            kw[name] = value
    config = Config(**kw)
    key = jax.random.PRNGKey(args.key)
    trainer = TR.make_train(config, lanes)
    names = ("act", "update", "sync_target", "evaluate", "heldout")
    times = {n: {"compile": 0.0, "run": 0.0} for n in names}
    wrapped = trainer._replace(**{n: Timed(getattr(trainer, n), n, times) for n in names})
    t0 = time.perf_counter()
    run = DR.Run(config, key, lanes=lanes, trainer=wrapped)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run.run()
    wall = time.perf_counter() - t0
    requests = float(np.asarray(run.requests()).sum())
    updates = int(run.counters["updates"])
    micro = float(run.counters["tot_stats"][:, TR.STAT_NAMES.index("micro_steps")].sum())
    evals = len(run.rows)
    compile_s = sum(t["compile"] for t in times.values())
    split = {n: times[n]["run"] for n in names}
    split["host"] = wall - compile_s - sum(split.values())

    # FLOPs from XLA's cost analysis: one update program (every lane), and one forward pass of the
    # network per acting micro-step (the acting chunk is a scan, whose body cost analysis may count
    # once); evaluation is reported as time only.
    net = N.for_config(config)
    params = N.init_params(jax.random.PRNGKey(0), net)
    fwd = jax.jit(lambda p, g, i, t: net.apply({"params": p}, g, i, t))
    fwd_flops = _flops(fwd.lower(params, *N.dummy_inputs(64)).compile()) / 64
    upd = trainer.update
    upd_flops = _flops(upd.lower(run.learner, run.values, jnp.ones(lanes, bool)).compile())
    flops = upd_flops * updates + fwd_flops * micro
    # the model's arithmetic, counted by hand: forward + backward (2x forward) per gradient sample,
    # plus the target network's forward where TD is trained; one forward per acting micro-step
    model = model_flops_per_sample(config)
    lane_updates = float(np.asarray(run.learner.updates).sum())
    model_flops = lane_updates * config.batch_size * model * (4 if trainer.terms.td else 3) + micro * model
    per_update_call = split["update"] / max(updates, 1)
    # the main command: 600K requests per lane, an evaluation at 0 and every 15K (41 per lane)
    eval_per = (split["evaluate"] + split["heldout"]) / max(evals, 1)
    train_s = wall - compile_s - split["evaluate"] - split["heldout"]
    main_rate = requests / (train_s + eval_per * lanes * 41 * requests / (lanes * 600_000))
    # the same at the schedule's steady number of updates (replay_ratio / batch per lane and unit),
    # whenever learning_starts lets the first one happen (a short run's count depends on that)
    per_unit = micro if getattr(config, "update_unit", "micro_step") == "micro_step" else requests
    steady_updates = per_unit / lanes * config.replay_ratio / config.batch_size
    steady_rate = requests / (split["act"] + split["host"] + split["sync_target"] + steady_updates * per_update_call
                              + eval_per * lanes * 41 * requests / (lanes * 600_000))
    return {"benchmark": "learning_throughput", "label": args.label, "algo": args.algo, "lanes": lanes,
            "encoder": list(getattr(config, "encoder", None) or (16, 32, 64, 96, 128, 64)),
            "devices": trainer.layout.devices if hasattr(trainer, "layout") else 1, "host_devices": len(jax.devices()),
            "worlds": config.n_worlds, "chunk": config.chunk, "batch": config.batch_size,
            "replay_ratio": config.replay_ratio, "kernels": getattr(config, "kernels", "flax"),
            "idle_lanes": getattr(config, "idle_lanes", "compute"),
            "requests": requests, "updates": updates, "micro_steps": micro, "evaluations": evals,
            "wall_s": wall, "init_s": init_s, "compile_s": compile_s,
            "compile": {n: times[n]["compile"] for n in names},
            "split_s": split, "split_share": {n: v / (wall - compile_s) for n, v in split.items()},
            "requests_per_s": requests / (wall - compile_s),
            "main_command_requests_per_s": main_rate, "main_command_steady_requests_per_s": steady_rate,
            "s_per_update_call": per_update_call, "eval_s_per_evaluation": eval_per,
            "forward_mflop_per_sample": fwd_flops / 1e6, "update_gflop_per_call": upd_flops / 1e9,
            "mflop_per_request": flops / requests / 1e6,
            "xla_cost_gflops": flops / (split["update"] + split["act"]) / 1e9,
            "model_mflop_per_sample": model / 1e6, "model_mflop_per_request": model_flops / requests / 1e6,
            "model_gflops": model_flops / (split["update"] + split["act"]) / 1e9,
            "update_gflops": upd_flops * updates / max(split["update"], 1e-9) / 1e9}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lanes", default="4,1,2", help="comma-separated lane counts, one JSON line each")
    ap.add_argument("--algo", default="ceil")
    ap.add_argument("--requests", type=int, default=6000, help="requests per lane")
    ap.add_argument("--eval-every", type=int, default=6000)
    ap.add_argument("--eval-layouts", type=int, default=100)
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--replay-ratio", type=float, default=None)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--devices", type=int, default=None, help="Config.devices (commits that have it)")
    ap.add_argument("--host-devices", type=int, default=None,
                    help="CPU devices JAX starts with (set before its backend starts)")
    ap.add_argument("--kernels", default=None, help="Config.kernels (commits that have it)")
    ap.add_argument("--eval-batched", default=None, type=lambda s: s == "yes")
    ap.add_argument("--encoder", default=None, type=lambda s: tuple(int(c) for c in s.split(",")),
                    help="Config.encoder as comma-separated channels, e.g. 16,32,64,64 (commits that have it)")
    ap.add_argument("--idle-lanes", default=None, help="Config.idle_lanes (commits that have it)")
    ap.add_argument("--key", type=int, default=0)
    ap.add_argument("--label", default="")
    args = ap.parse_args(argv)
    _early_device_setup(argv)
    import jax

    import ceil_jax  # noqa: F401  (first: it sets the CPU device count before JAX's backend starts)
    peak = matmul_gflops()
    for lanes in (int(x) for x in args.lanes.split(",")):
        row = measure(args, lanes)
        row |= {"ceil_jax": os.path.dirname(ceil_jax.__file__), "matmul_gflops": peak, "share_of_matmul_peak": row["model_gflops"] / peak, "jax": jax.__version__,
                "machine": platform.machine(), "cpus": os.cpu_count(), "processor": platform.processor()}
        print(json.dumps(row), flush=True)
    print(json.dumps({"benchmark": "learning_throughput", "label": args.label, "what": "matmul_after",
                      "matmul_gflops": matmul_gflops()}), flush=True)


if __name__ == "__main__":
    main()
